"""Archives as ``--raw`` (``ust_bench.data.archives``): members are listed in sorted order, read in place, give the
same prepared data as the extracted directory, and bad members are named ``archive!member:line [field]``."""

from __future__ import annotations

import io
import json
import tarfile
import zipfile
from pathlib import Path

import numpy as np
import pytest

from conftest import manifest_without_timing, pack, prepared_files, require_data, write_scene
from ust_bench.data.archives import ArchiveMember, list_members, prefetch, read_bytes, sibling, source_from_label
from ust_bench.data.datamodule import PointSetDataModule
from ust_bench.data.files import discover_files
from ust_bench.datasets import DATASETS
from ust_bench.datasets.apolloscape import reader as apolloscape
from ust_bench.datasets.argoverse.av1 import read_av1_csv
from ust_bench.datasets.argoverse.reader import discover_av1
from ust_bench.datasets.ngsim.synthetic import write_ngsim
from ust_bench.errors import InputError

KINDS = (".zip", ".tar", ".tar.gz", ".tgz", ".tar.xz")


def _prepare(dataset: str, raw: object, cache: Path, workers: int = 2) -> tuple[Path, dict]:
    directory, manifest, reused = PointSetDataModule(
        DATASETS[dataset], raw=raw, cache_root=cache, workers=workers
    ).run_prepare()
    assert not reused
    return directory, manifest


@pytest.fixture(scope="module")
def scenes(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Five ApolloScape-format files in ``scenes/`` (index 2 of the sorted names is the validation file)."""
    d = tmp_path_factory.mktemp("apollo") / "scenes"
    d.mkdir()
    for i in range(5):
        write_scene(d / f"result_{i:04d}_1_frame.txt", seed=i, n_frames=24)
    return d


@pytest.mark.parametrize("suffix", KINDS)
def test_members_are_discovered_sorted_and_prepare_like_the_directory(
    scenes: Path, tmp_path: Path, suffix: str
) -> None:
    archive = pack(scenes, tmp_path / f"scenes{suffix}", reverse=True)  # physical order: reversed names
    found = apolloscape.discover(archive)
    assert all(isinstance(m, ArchiveMember) for m in found)
    assert [str(m) for m in found] == [f"{archive}!scenes/{p.name}" for p in sorted(scenes.glob("*.txt"))]
    assert [m.size for m in found] == [p.stat().st_size for p in sorted(scenes.glob("*.txt"))]
    want, want_manifest = _prepare("apolloscape", scenes, tmp_path / "from-dir")
    got, got_manifest = _prepare("apolloscape", archive, tmp_path / "from-archive")
    assert prepared_files(got) == prepared_files(want)  # the same samples, byte for byte
    assert got_manifest["splits"] == want_manifest["splits"]
    src = got_manifest["sources"][0]
    assert src["path"] == f"{archive.resolve()}!scenes/result_0000_1_frame.txt"
    assert src["archive_size"] == archive.stat().st_size and src["size"] == found[0].size


def test_prefetch_reads_an_unsorted_compressed_tar_with_or_without_room_to_hold_members(
    scenes: Path, tmp_path: Path
) -> None:
    archive = pack(scenes, tmp_path / "scenes.tar.gz", reverse=True)
    members = list_members(archive)
    for budget in (0, 1 << 30):  # 0: every member behind the cursor restarts the stream
        got = list(prefetch(members, budget=budget))
        assert [m.member for m in got] == [m.member for m in members]
        assert [m.data for m in got] == [(scenes / m.name).read_bytes() for m in members]
    # a member asked for twice, out of order, and a plain file pass through too
    plain = sorted(scenes.glob("*.txt"))[0]
    order = [members[3], plain, members[1], members[3]]
    got = list(prefetch(order, budget=0))
    assert got[1] == plain and [read_bytes(s) for s in got] == [read_bytes(s) for s in order]


def test_the_cache_key_covers_the_archive_and_each_member(scenes: Path, tmp_path: Path) -> None:
    archive = pack(scenes, tmp_path / "scenes.zip")
    first, _ = _prepare("apolloscape", archive, tmp_path / "c", workers=1)  # this process opens the archive
    changed = tmp_path / "changed" / "scenes"
    changed.mkdir(parents=True)
    for p in scenes.glob("*.txt"):
        (changed / p.name).write_bytes(p.read_bytes())
    write_scene(changed / "result_0001_1_frame.txt", seed=99, n_frames=24)  # one member's content differs
    pack(changed, archive)  # the same archive path, rewritten
    second, _ = _prepare("apolloscape", archive, tmp_path / "c", workers=1)
    assert second != first
    want, _ = _prepare("apolloscape", changed, tmp_path / "d", workers=1)
    assert prepared_files(second) == prepared_files(want)  # read afresh, not through the old archive's handle


AV = "00000000-0000-0000-0000-000000000000"
AG = "00000000-0000-0000-0000-00000000aaaa"


def _av1_csv(path: Path, seed: int, bad_x_on_line: int | None = None) -> Path:
    """A tiny Argoverse 1 CSV: 50 jittered 10 Hz steps of the AV and the AGENT (header = line 1)."""
    rng = np.random.default_rng(seed)
    ts = 300.0 + np.arange(50) * 0.1 + rng.uniform(-0.02, 0.02, 50)
    lines = ["TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME"]
    for k, t in enumerate(ts.tolist()):
        lines.append(f"{t!r},{AV},AV,{k * 0.5},-3.0,PIT")
        lines.append(f"{t!r},{AG},AGENT,{float(k) + seed},0.0,PIT")
    if bad_x_on_line is not None:
        fields = lines[bad_x_on_line - 1].split(",")
        fields[3] = "abc"
        lines[bad_x_on_line - 1] = ",".join(fields)
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("suffix", [".zip", ".tar.gz"])
@pytest.mark.parametrize("workers", [1, 2])
def test_a_bad_member_is_named_archive_member_line_and_field(tmp_path: Path, suffix: str, workers: int) -> None:
    seqs = tmp_path / "seqs"
    seqs.mkdir()
    for i in (1, 3, 4, 5):
        _av1_csv(seqs / f"{i}.csv", seed=i)
    _av1_csv(seqs / "2.csv", seed=2, bad_x_on_line=5)
    archive = pack(seqs, tmp_path / f"seqs{suffix}")
    with pytest.raises(InputError) as err:
        _prepare("argoverse", archive, tmp_path / "cache", workers=workers)
    assert str(err.value) == f'{archive}!seqs/2.csv:5 [X]: not a number: "abc"'
    assert not list((tmp_path / "cache").rglob("*.parquet"))  # nothing that looks prepared


def test_a_damaged_archive_or_member_is_an_input_error(scenes: Path, tmp_path: Path) -> None:
    zipped = pack(scenes, tmp_path / "scenes.zip")
    data = zipped.read_bytes()
    (tmp_path / "cut.zip").write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match=r"cut\.zip: not a readable \.zip archive"):
        apolloscape.discover(tmp_path / "cut.zip")
    tgz = pack(scenes, tmp_path / "scenes.tgz").read_bytes()
    (tmp_path / "cut.tgz").write_bytes(tgz[: len(tgz) // 2])
    with pytest.raises(InputError, match=r"cut\.tgz: not a readable \.tgz archive"):
        apolloscape.discover(tmp_path / "cut.tgz")
    # a stored member with one flipped byte: its CRC fails when it is read
    stored = tmp_path / "stored.zip"
    with zipfile.ZipFile(stored, "w", zipfile.ZIP_STORED) as zf:
        for p in sorted(scenes.glob("*.txt")):
            zf.write(p, f"scenes/{p.name}")
        info = zf.getinfo("scenes/result_0001_1_frame.txt")
    raw = bytearray(stored.read_bytes())
    raw[info.header_offset + 30 + len(info.filename) + 10] ^= 0xFF
    stored.write_bytes(bytes(raw))
    member = next(m for m in list_members(stored) if m.name == "result_0001_1_frame.txt")
    with pytest.raises(InputError, match=r"stored\.zip!scenes/result_0001_1_frame\.txt: cannot read the archive"):
        apolloscape.read(member)
    with pytest.raises(InputError, match="no such file"):
        apolloscape.discover(tmp_path / "missing.tar.gz")
    other = tmp_path / "other"
    other.mkdir()
    (other / "readme.md").write_text("no trajectories here\n")
    with pytest.raises(InputError, match=r"no ApolloScape files \(\*\.txt\) in this archive"):
        apolloscape.discover(pack(other, tmp_path / "other.zip"))


def test_a_label_names_its_member_again(scenes: Path, tmp_path: Path) -> None:
    archive = pack(scenes, tmp_path / "scenes.tar")
    member = list_members(archive)[2]
    assert source_from_label(str(member)) == member and source_from_label(str(archive)) == archive
    assert read_bytes(member) == (scenes / member.name).read_bytes()  # a plain tar: random access


def test_ngsim_from_archives_prepares_like_the_directory(tmp_path: Path) -> None:
    raw = tmp_path / "ngsim"
    write_ngsim(raw, n_vehicles=40, duration_s=30.0, seed=2)
    want, _ = _prepare("ngsim", raw, tmp_path / "dir")
    for suffix in (".zip", ".tar.gz"):
        got, manifest = _prepare("ngsim", pack(raw, tmp_path / f"ngsim{suffix}"), tmp_path / suffix)
        assert prepared_files(got) == prepared_files(want)
        assert manifest["sources"][0]["path"].endswith(f"ngsim{suffix}!ngsim/us101-0750-0805.txt")


# ----------------------------------------------------------------------------------------------------------------
# Real data


def test_real_av1_archive_members_prepare_like_the_sample_directory(tmp_path: Path) -> None:
    """The 200 sample CSVs are among the 2,927 of ``forecasting_3k.tar.gz``: read from the archive, they give the
    directory's shards byte for byte."""
    archive = require_data("argoverse1", "forecasting_3k.tar.gz")
    sample = require_data("argoverse1", "forecasting_sample")
    members = list_members(archive)
    assert len(members) == 2927 and all(m.folder == "forecasting_3k" and m.stem.isdigit() for m in members)
    names = {p.name for p in sample.glob("*.csv")}
    chosen = [m for m in members if m.name in names]
    assert len(chosen) == 200 and discover_av1(chosen) == chosen
    rec, info = read_av1_csv(chosen[0])
    assert rec.source == chosen[0] and info.seq_id == chosen[0].stem
    want, want_manifest = _prepare("argoverse", sample, tmp_path / "dir")
    got, got_manifest = _prepare("argoverse", chosen, tmp_path / "archive")
    assert prepared_files(got) == prepared_files(want)
    assert got_manifest["totals"] == want_manifest["totals"]


@pytest.mark.slow
def test_real_av1_archive_prepared_straight_from_the_archive(tmp_path: Path) -> None:
    archive = require_data("argoverse1", "forecasting_3k.tar.gz")
    directory, manifest = _prepare("argoverse", archive, tmp_path / "cache")
    splits = manifest["splits"]
    assert manifest["totals"]["files"] == 2927 and manifest["skipped"] == {}
    assert splits["train"]["samples"] + splits["val"]["samples"] == 2927  # one window per sequence
    assert splits["val"]["files"] == 2927 // 5 + (2927 % 5 > 2)  # sorted index i % 5 == 2


@pytest.mark.parametrize("suffix", [".zip", ".tar", ".tar.gz"])
def test_real_av2_scenarios_from_archives_find_their_maps(tmp_path: Path, suffix: str) -> None:
    """AV2 scenarios read from an archive take their log map from the same archive folder: the lane tables (built
    in the pool workers) equal the directory's."""
    scenarios = require_data("argoverse2", "forecasting_scenarios")
    want, want_manifest = _prepare("argoverse2", scenarios, tmp_path / "dir")
    assert want_manifest["extra"]["lanes"] and list(want.glob("*/lanes-*.parquet"))
    if suffix == ".zip":  # the lane hook gives the same rows in this process as in the workers
        assert prepared_files(_prepare("argoverse2", scenarios, tmp_path / "one", workers=1)[0]) == prepared_files(want)
    got, got_manifest = _prepare("argoverse2", pack(scenarios, tmp_path / f"av2{suffix}"), tmp_path / "archive")
    assert prepared_files(got) == prepared_files(want)
    assert json.dumps(got_manifest["splits"]) == json.dumps(want_manifest["splits"])
    assert manifest_without_timing(got)["extra"] == manifest_without_timing(want)["extra"]


def test_member_names_as_tar_writes_them_from_a_dot(tmp_path: Path) -> None:
    """``tar -czf x.tgz -C dir .`` stores ``./top/a.txt``: the names keep their spelling, the depth rule of a
    non-recursive search and a member's siblings still work."""
    archive = tmp_path / "dot.tgz"
    with tarfile.open(archive, "w:gz") as tf:
        for name in ("./top/a.txt", "./top/b.json", "./top/sub/deeper/c.txt", "d.txt"):
            info = tarfile.TarInfo(name)
            info.size = len(name)
            tf.addfile(info, io.BytesIO(name.encode()))
    flat = discover_files(archive, "*.txt", "text", recursive=False)
    assert [m.member for m in flat] == ["d.txt", "./top/a.txt"]  # sorted by name parts: ("d.txt",) < ("top", ...)
    assert len(discover_files(archive, "*.txt", "text")) == 3
    a = flat[1]
    assert a.folder == "top" and sibling(a, "b.json").member == "./top/b.json" and sibling(a, "x.json") is None
    assert read_bytes(sibling(a, "b.json")) == b"./top/b.json"
