"""ust-bench: UST trajectory prediction benchmark."""

__version__ = "0.1.0"
