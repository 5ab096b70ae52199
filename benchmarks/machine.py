"""What machine a benchmark ran on: every absolute figure names it (imported by the scripts beside this file)."""

from __future__ import annotations

from ust_bench.bench.records import cpu_model

__all__ = ["cpu_model"]
