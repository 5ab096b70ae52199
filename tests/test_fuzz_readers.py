"""Seeded fuzzing of every reader through ``ust-bench prepare``: damaged input fails cleanly or not at all.

Small real files of each format (copied from the data root into ``tmp_path``) and, where the data root has none
that is small, the project's synthetic writers (NGSIM: the root holds no raw file; the Argoverse 1 vector map: the
real ones are megabytes), are damaged in one of six ways (:data:`DAMAGES`) and prepared with
``typer.testing.CliRunner`` on ``ust_bench.cli.app`` (:data:`INPUTS`). Each case must either succeed (exit 0), or
exit 2 with exactly one stderr line ``error: ...`` that names the damaged file once and shows no Python repr
(``np.float64(...)``, ``'\\x..'``); a failure must leave the cache root as it was (no new prepared directory, no
staging directory or temporary file, the prepared directory already there untouched), and nothing may exit 1 or
raise (docs/datasets.md, "Bad input").

The default run is one seeded case per (input, damage) pair; ``test_fuzz_readers_many`` (slow) runs many seeds.
"""

from __future__ import annotations

import shutil
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import pack, require_data
from ust_bench.cli import app

# ----------------------------------------------------------------------------------------------------------------
# Damage: each takes the file's bytes and a generator and returns the damaged bytes


def _lines(data: bytes) -> list[bytes]:
    return data.splitlines(keepends=True) or [b""]


def truncate(data: bytes, rng: np.random.Generator) -> bytes:
    """Cut the file at a random byte (possibly to nothing)."""
    return data[: int(rng.integers(0, max(len(data), 1)))]


def replace_byte(data: bytes, rng: np.random.Generator) -> bytes:
    """One byte at a random position becomes another, printable half of the time (a typo), else any byte."""
    if not data:
        return b"\x00"
    i = int(rng.integers(0, len(data)))
    pool = b"0123456789.-e,\t nNaI" if rng.random() < 0.5 else bytes(range(256))
    new = bytes([pool[int(rng.integers(0, len(pool)))]])
    if new == data[i : i + 1]:
        new = bytes([(data[i] + 1) % 256])
    return data[:i] + new + data[i + 1 :]


def duplicate_line(data: bytes, rng: np.random.Generator) -> bytes:
    """A random line appears twice in a row."""
    lines = _lines(data)
    i = int(rng.integers(0, len(lines)))
    copy = lines[i] if lines[i].endswith(b"\n") else lines[i] + b"\n"
    return b"".join(lines[:i] + [copy] + lines[i:])


def blank_line(data: bytes, rng: np.random.Generator) -> bytes:
    """An empty line before a random line (or at the end)."""
    lines = _lines(data)
    i = int(rng.integers(0, len(lines) + 1))
    return b"".join(lines[:i] + [b"\n"] + lines[i:])


def delete_field(data: bytes, rng: np.random.Generator) -> bytes:
    """One field of a random line goes, with its separator (``,`` for CSV, else tabs or spaces)."""
    lines = _lines(data)
    i = int(rng.integers(0, len(lines)))
    body = lines[i].rstrip(b"\r\n")
    end = lines[i][len(body) :]
    sep = b"," if b"," in body else b"\t" if b"\t" in body else b" "
    fields = body.split(sep)
    if len(fields) > 1:
        del fields[int(rng.integers(0, len(fields)))]
    else:
        fields = []
    lines[i] = sep.join(fields) + end
    return b"".join(lines)


def binary_junk(data: bytes, rng: np.random.Generator) -> bytes:
    """1 to 64 random bytes inserted at a random position."""
    i = int(rng.integers(0, len(data) + 1))
    junk = rng.integers(0, 256, size=int(rng.integers(1, 65)), dtype=np.uint8).tobytes()
    return data[:i] + junk + data[i:]


DAMAGES: Final[dict[str, Callable[[bytes, np.random.Generator], bytes]]] = {
    "truncate": truncate,
    "replace_byte": replace_byte,
    "duplicate_line": duplicate_line,
    "blank_line": blank_line,
    "delete_field": delete_field,
    "binary_junk": binary_junk,
}

# ----------------------------------------------------------------------------------------------------------------
# Inputs: each writes a pristine input into a folder and says which file to damage and how to prepare it


@dataclass(frozen=True)
class Input:
    """A prepare-able input: the CLI arguments after ``prepare`` and the file the damage goes to."""

    args: list[str]
    target: Path


def _copy(src: Path, dest: Path) -> Path:
    dest.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(src, dest)  # copyfile: the copy is writable even though the data root is read-only
    return dest


#: Small real ApolloScape training files (200 and 244 rows).
APOLLO_FILES: Final[tuple[str, ...]] = ("result_9049_4_frame.txt", "result_9050_2_frame.txt")
#: Small real Argoverse 1 sequences.
AV1_FILES: Final[tuple[str, ...]] = ("36.csv", "188.csv")
#: A real Argoverse 2 scenario with a future (about 100 KiB of parquet and of map JSON).
AV2_SCENARIO: Final[str] = "0a0a2bb7-c4f4-44cd-958a-9ee15cb34aca"
#: The smallest real ETH/UCY scene.
ETHUCY_FILE: Final[str] = "uni_examples.txt"


def _apollo_dir(root: Path) -> Path:
    raw = root / "raw"
    for name in APOLLO_FILES:
        _copy(require_data("apolloscape", "prediction_train", name), raw / name)
    return raw


def apolloscape(root: Path) -> Input:
    raw = _apollo_dir(root)
    return Input(["apolloscape", "--raw", str(raw)], raw / APOLLO_FILES[0])


def apolloscape_test(root: Path) -> Input:
    """The first 12 frames (two sequences) of the real test input."""
    src = require_data("apolloscape", "prediction_test", "prediction_test.txt")
    lines = src.read_text().splitlines(keepends=True)
    frames = list(dict.fromkeys(ln.split()[0] for ln in lines))[:12]
    keep = [ln for ln in lines if ln.split()[0] in set(frames)]
    raw = root / "raw"
    _copy(require_data("apolloscape", "prediction_train", APOLLO_FILES[0]), raw / APOLLO_FILES[0])
    (raw / "prediction_test.txt").write_text("".join(keep))
    return Input(["apolloscape", "--raw", str(raw)], raw / "prediction_test.txt")


def _synthetic_av1(root: Path) -> tuple[Path, Path]:
    from ust_bench.datasets.argoverse.synthetic import write_argoverse

    return write_argoverse(root / "synthetic", n_sequences=2, seed=3)


def argoverse(root: Path) -> Input:
    """Real sequences, prepared with a (synthetic) map directory, so that their city picks a map."""
    raw = root / "raw"
    for name in AV1_FILES:
        _copy(require_data("argoverse1", "forecasting_sample", name), raw / name)
    _, map_dir = _synthetic_av1(root)
    return Input(["argoverse", "--raw", str(raw), "--map-dir", str(map_dir)], raw / AV1_FILES[0])


def argoverse_map(root: Path) -> Input:
    """Synthetic sequences and their vector-map XML (the real maps are megabytes); the map is damaged."""
    from ust_bench.datasets.argoverse.av1_map import av1_vector_map_name

    csv_dir, map_dir = _synthetic_av1(root)
    return Input(["argoverse", "--raw", str(csv_dir), "--map-dir", str(map_dir)], map_dir / av1_vector_map_name("PIT"))


def _av2_dir(root: Path) -> Path:
    raw = root / "raw" / AV2_SCENARIO
    src = require_data("argoverse2", "forecasting_scenarios", AV2_SCENARIO)
    for p in src.iterdir():
        _copy(p, raw / p.name)
    return raw


def argoverse2(root: Path) -> Input:
    raw = _av2_dir(root)
    return Input(["argoverse2", "--raw", str(raw.parent)], raw / f"scenario_{AV2_SCENARIO}.parquet")


def argoverse2_map(root: Path) -> Input:
    raw = _av2_dir(root)
    return Input(["argoverse2", "--raw", str(raw.parent)], raw / f"log_map_archive_{AV2_SCENARIO}.json")


def ethucy(root: Path) -> Input:
    raw = root / "raw"
    _copy(require_data("ethucy", "all_data", ETHUCY_FILE), raw / ETHUCY_FILE)
    return Input(["ethucy", "--raw", str(raw), "--fold", "eth"], raw / ETHUCY_FILE)


def ngsim(root: Path) -> Input:
    """A small synthetic raw file: the data root holds only a derived extract, not the raw text format."""
    from ust_bench.datasets.ngsim.synthetic import write_ngsim

    path = write_ngsim(root / "raw", name="i80-1600-1615", n_vehicles=12, duration_s=20.0, seed=5)
    return Input(["ngsim", "--raw", str(path.parent)], path)


def _archive(suffix: str) -> Callable[[Path], Input]:
    def build(root: Path) -> Input:
        archive = pack(_apollo_dir(root), root / f"raw{suffix}")
        shutil.rmtree(root / "raw")
        return Input(["apolloscape", "--raw", str(archive)], archive)

    build.__name__ = f"archive{suffix}"
    return build


INPUTS: Final[dict[str, Callable[[Path], Input]]] = {
    "apolloscape": apolloscape,
    "apolloscape_test": apolloscape_test,
    "argoverse": argoverse,
    "argoverse_map": argoverse_map,
    "argoverse2": argoverse2,
    "argoverse2_map": argoverse2_map,
    "ethucy": ethucy,
    "ngsim": ngsim,
    "tar.gz": _archive(".tar.gz"),
    "tar.xz": _archive(".tar.xz"),
    "zip": _archive(".zip"),
}

# ----------------------------------------------------------------------------------------------------------------
# One case


def _snapshot(root: Path) -> set[str]:
    return {p.relative_to(root).as_posix() for p in root.rglob("*")} if root.exists() else set()


@pytest.fixture(scope="module")
def pristine(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, Input, Path]]:
    """Each input written once, and prepared once into its own cache root (which must succeed)."""
    out = {}
    for name, build in INPUTS.items():
        root = tmp_path_factory.mktemp(f"pristine-{name}")
        given = build(root / "input")
        cache = root / "cache"
        result = CliRunner().invoke(app, ["prepare", *given.args, "--out", str(cache), "--workers", "1"])
        assert result.exit_code == 0, f"{name}: the undamaged input fails:\n{result.output}"
        out[name] = (root / "input", given, cache)
    return out


def run_case(pristine: dict[str, tuple[Path, Input, Path]], tmp: Path, name: str, damage: str, seed: int) -> str:
    """Damage one copy of input ``name`` and prepare it.

    The case's cache root starts as a copy of the undamaged input's prepared cache, so a failure must also leave an
    existing prepared directory alone. Every fourth seed prepares on two worker processes (the errors then cross a
    pickle, and the pool must wind down cleanly).

    Returns:
        ``"ok"`` or the error line.

    Raises:
        AssertionError: the case breaks the contract (the module docstring).
    """
    src_root, given, src_cache = pristine[name]
    root = tmp / f"{name}-{damage}-{seed}"
    shutil.copytree(src_root, root / "input")
    target = root / "input" / given.target.relative_to(src_root)
    args = [a.replace(str(src_root), str(root / "input")) for a in given.args]
    cache = root / "cache"
    shutil.copytree(src_cache, cache)
    rng = np.random.default_rng([seed, list(INPUTS).index(name), list(DAMAGES).index(damage)])
    target.write_bytes(DAMAGES[damage](target.read_bytes(), rng))
    before = _snapshot(cache)
    workers = "2" if seed % 4 == 3 else "1"
    result = CliRunner().invoke(app, ["prepare", *args, "--out", str(cache), "--workers", workers])
    after = _snapshot(cache)
    where = f"{name}/{damage}/seed {seed}"
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        tb = "".join(traceback.format_exception(result.exception))
        raise AssertionError(f"{where}: raised {type(result.exception).__name__}:\n{tb}")
    if result.exit_code == 0:
        new = after - before
        assert not any(part.startswith(".") for p in new for part in p.split("/")), f"{where}: temporary files {new}"
        assert "error" not in result.stderr, f"{where}: prepared, but stderr says {result.stderr!r}"
        return "ok"
    assert result.exit_code == 2, f"{where}: exit {result.exit_code}:\n{result.output}"
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), f"{where}: stderr is not one error line: {lines}"
    line = lines[0]
    assert line.count(str(target)) == 1, f"{where}: the error does not name {target} once: {line}"
    assert "np." not in line and "\\x" not in line, f"{where}: a Python repr in the message: {line}"
    assert after == before, f"{where}: the failed prepare changed the cache: {sorted(after ^ before)}"
    return line


def _run(pristine: dict[str, tuple[Path, Input, Path]], tmp: Path, seeds: range) -> dict[str, int]:
    """Every (input, damage) pair once per seed; fails listing every case that broke the contract."""
    counts = {"prepared": 0, "failed cleanly": 0}
    broken = []
    for seed in seeds:
        for name in INPUTS:
            for damage in DAMAGES:
                try:
                    ended = run_case(pristine, tmp, name, damage, seed)
                except AssertionError as exc:
                    broken.append(str(exc))
                    continue
                counts["prepared" if ended == "ok" else "failed cleanly"] += 1
    n = len(seeds) * len(INPUTS) * len(DAMAGES)
    ok, failed = counts["prepared"], counts["failed cleanly"]
    print(f"fuzz: {n} cases: {ok} prepared, {failed} failed cleanly, {len(broken)} broke the contract")
    assert not broken, f"{len(broken)} of {n} cases broke the contract:\n" + "\n\n".join(broken)
    return counts


def test_fuzz_readers(pristine: dict[str, tuple[Path, Input, Path]], tmp_path: Path) -> None:
    """One seeded case per (input, damage) pair: 66 cases, a few seconds."""
    counts = _run(pristine, tmp_path, range(1))
    assert counts["failed cleanly"] > 0  # the damage does reach the readers


@pytest.mark.slow
def test_fuzz_readers_many(pristine: dict[str, tuple[Path, Input, Path]], tmp_path: Path) -> None:
    """Twenty more seeds: 1,320 cases (about four minutes on this machine)."""
    _run(pristine, tmp_path, range(1, 21))
