"""Stores with killed writers and damaged segments: what ``info``, ``Store``, pretraining and
``recover`` say about them (issue 12, points 5-7)."""

from __future__ import annotations

import hashlib
import re

import numpy as np
import pytest

from costar_data.encoder.cli import main as pretrain_main
from costar_data.store import CorruptSegmentError, Store
from costar_data.store.cli import main


def _fingerprint(store: Store) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(store.segments_dir.iterdir()) if p.is_file()}


def _run(capsys, *argv: object) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def _killed_writer(store: Store, tasks, episode, n: int) -> None:
    """A writer that wrote ``n`` episodes, then its process died (no footer, no rename)."""
    writer = store.writer(tasks, policy="random", seed=1)
    rng = np.random.default_rng(7)
    for i in range(n):
        writer.write_episode(episode(tasks[i % len(tasks)], rng))
    writer._file.close()  # the lock goes with the process


def _two_segments_one_cut(write_store) -> tuple[Store, str, str]:
    """Two closed segments of 8 episodes each; the second is cut to half its size."""
    store, _ = write_store(segments=2)
    healthy, damaged = sorted(p.name for p in store.segments_dir.glob("*.mcap"))
    path = store.segments_dir / damaged
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    return store, healthy, damaged


def test_info_shows_partial_segments_and_points_at_recover(write_store, tasks, episode, capsys):
    store, _ = write_store(segments=1)
    _killed_writer(store, tasks, episode, 3)
    (partial,) = store.segments_dir.glob("*.mcap.partial")
    code, out, err = _run(capsys, "info", store.path)
    assert code == 0 and err == ""
    assert "total (1 segments)" in out
    assert "unfinished: 1 .partial segments" in out
    assert re.search(rf"{re.escape(partial.name)}\s+\d+ bytes\s+left by a writer that stopped",
                     out)
    assert f"costar-data recover {store.path}" in out
    # while a live writer holds its partial, info says so and does not suggest recovering it
    with store.writer(tasks) as live:
        live.write_episode(episode(tasks[0], np.random.default_rng(3)))
        code, out, _ = _run(capsys, "info", store.path)
        assert code == 0 and f"{live.partial_path.name}" in out
        assert re.search(rf"{re.escape(live.partial_path.name)}\s+\d+ bytes\s+being written",
                         out)
        assert "salvages the whole episodes of the 1 left by stopped writers" in out


def test_info_reports_healthy_segments_and_names_the_damaged_one(write_store, tasks, capsys):
    store, healthy, damaged = _two_segments_one_cut(write_store)
    before = _fingerprint(store)
    code, out, err = _run(capsys, "info", store.path)
    assert code == 1
    lines = out.splitlines()
    assert lines[-1].startswith("total (1 segments)") and lines[-1].split()[3] == "8"
    assert any(line.startswith(tasks[0].id) and line.split()[1] == "2" for line in lines)
    (problem,) = err.splitlines()
    assert problem.startswith(f"costar-data: error: {store.segments_dir / damaged}: ")
    assert "left out of the table" in problem and "costar-data recover" in problem
    assert "Traceback" not in err and healthy not in err
    assert _fingerprint(store) == before


def test_loading_refuses_by_default_and_goes_on_only_when_asked(write_store, capsys):
    store, healthy, damaged = _two_segments_one_cut(write_store)
    before = _fingerprint(store)
    with pytest.raises(CorruptSegmentError) as refused:
        Store(store.path).episodes()
    message = str(refused.value)
    assert str(store.segments_dir / damaged) in message and "\n" not in message
    assert "costar-data recover" in message and "skip_damaged=True" in message

    # the explicit opt-in: the healthy segment only, and the store says what it left out
    lenient = Store(store.path, skip_damaged=True)
    assert set(lenient.episodes().column("segment").to_pylist()) == {healthy}
    assert lenient.load()["reward"].shape[0] == 8 * 50
    assert list(lenient.catalog().damaged) == [damaged]
    assert _fingerprint(store) == before

    # costar-pretrain-encoder refuses with the same one line and a non-zero exit
    code = pretrain_main(["--store", str(store.path), "--out", str(store.path.parent / "enc"),
                          "--quiet"])
    _, err = capsys.readouterr()
    assert code == 1 and len(err.splitlines()) == 1
    assert str(store.segments_dir / damaged) in err and "costar-data recover" in err
    assert not (store.path.parent / "enc").exists()
    assert _fingerprint(store) == before


def test_recover_on_a_half_cut_segment_does_not_claim_a_count(write_store, capsys):
    store, _, damaged = _two_segments_one_cut(write_store)
    size = (store.segments_dir / damaged).stat().st_size
    code, out, _ = _run(capsys, "recover", store.path)
    assert code == 0
    (line,) = [line for line in out.splitlines() if line.startswith("recovered ")]
    kept = int(re.search(r"kept (\d+) episodes", line).group(1))
    assert 0 < kept < 8  # the rest of the 8 went with the cut-off half
    assert "lost at least 1 episode:" in line and "not recorded anywhere" in line
    unread = int(re.search(r"the last (\d+) bytes cannot be read", line).group(1))
    stopped = int(re.search(r"stopped at byte (\d+)", line).group(1))
    assert unread == size - stopped > 0
    assert "at least one episode each" in out.splitlines()[-1]
    # what was salvaged is readable, and the damaged original is kept aside
    assert Store(store.path).episodes().num_rows == 8 + kept
    assert (store.segments_dir / ".recovered" / damaged).stat().st_size == size
