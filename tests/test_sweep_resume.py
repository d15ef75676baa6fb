"""``pedmpc scenario sweep`` never loses work: outputs checked first, streamed episodes, Ctrl-C,
``--resume``, failed episodes recorded.

The sweeps use ``sidewalk_walkers`` (no conflict: ~0.6 s per episode) with the ``none`` and
``cv`` predictors on a few seeds.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from scenarios.cli import main
from scenarios.outputs import OutputError
from scenarios.spec import library_dir, load_scenario
from scenarios.sweep_store import EPISODES, MANIFEST, EpisodeStore, sweep_tasks

REPO = Path(__file__).resolve().parents[1]
SWEEP = [
    "scenario",
    "sweep",
    "--scenarios",
    "sidewalk_walkers",
    "--predictor",
    "none,cv",
    "--workers",
    "1",
    "--no-progress",
]
TIMING = {
    "solve_ms_mean",
    "solve_ms_median",
    "solve_ms_p95",
    "solve_ms_max",
    "wall_time_s",
    "real_time_factor",
    "real_time_factor_median",
}


def _rows(folder: Path) -> list[str]:
    """The folder's episodes.jsonl rows without timing fields, as sorted JSON texts."""
    lines = (folder / EPISODES).read_text().splitlines()
    return sorted(
        json.dumps({k: v for k, v in json.loads(line).items() if k not in TIMING}, sort_keys=True)
        for line in lines
    )


def _table(folder: Path) -> list[list[str]]:
    """table.md's tables (the header line left out) without the solve-time columns."""
    body = (folder / "table.md").read_text().split("\n\n", 1)[1]
    rows = [
        [c.strip() for c in line.strip("|").split("|")] for line in body.splitlines() if line.startswith("|")
    ]
    keep = [i for i, name in enumerate(rows[0]) if not name.startswith("solve ms")]
    return [[r[i] for i in keep] for r in rows]


def _summary(folder: Path) -> list[dict[str, str]]:
    with (folder / "summary.csv").open() as fh:
        return [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader(fh)]


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def _children(pid: int) -> list[int]:
    """Process ids whose parent is ``pid`` (Linux /proc)."""
    return [
        int(stat.parent.name)
        for stat in Path("/proc").glob("[0-9]*/stat")
        if _stat(stat.parent.name)[1:2] == [str(pid)]
    ]


def _stat(pid: int | str) -> list[str]:
    """State and parent id (and the rest) of /proc/<pid>/stat; [] for a process that is gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return []


def _running(pid: int) -> bool:
    return _stat(pid)[:1] not in ([], ["Z"], ["X"])


def _start_and_interrupt(tmp_path: Path, args: list[str]) -> tuple[subprocess.Popen, str, float, list[int]]:
    """Start the CLI in ``tmp_path``, send SIGINT once ``a/episodes.jsonl`` holds a line.

    Returns the process, its stderr, the seconds from the signal to its exit and its child
    processes just before the signal.
    """
    paths = [str(REPO), *filter(None, [os.environ.get("PYTHONPATH")])]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(paths)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "scenarios.cli", *args],
        cwd=tmp_path,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    jsonl = tmp_path / "a" / EPISODES
    deadline = time.monotonic() + 90
    while not (jsonl.is_file() and jsonl.read_text().count("\n") >= 1):
        assert proc.poll() is None, proc.communicate()[1]
        assert time.monotonic() < deadline, "no episode finished within 90 s"
        time.sleep(0.05)
    children = _children(proc.pid)
    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    return proc, err, time.monotonic() - t0, children


def test_output_checked_before_any_work(tmp_path, monkeypatch, capsys):
    import scenarios.study

    calls = []
    monkeypatch.setattr(scenarios.study, "stream_study", lambda *a, **k: calls.append(a))
    (tmp_path / "afile").write_text("x")
    assert main([*SWEEP, "--seeds", "1", "--out", str(tmp_path / "afile" / "sub")]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err
    assert main([*SWEEP, "--seeds", "1", "--out", str(tmp_path / "afile")]) == 2
    assert "--out" in capsys.readouterr().err
    assert calls == [] and (tmp_path / "afile").read_text() == "x"
    assert main([*SWEEP, "--seeds", "1", "--resume"]) == 2  # --resume names its folder
    assert "--resume needs --out" in capsys.readouterr().err
    assert main([*SWEEP, "--seeds", "1", "--resume", "--out", str(tmp_path / "new")]) == 2
    assert "does not exist" in capsys.readouterr().err and not (tmp_path / "new").exists()
    (tmp_path / "empty").mkdir()
    assert main([*SWEEP, "--seeds", "1", "--resume", "--out", str(tmp_path / "empty")]) == 2
    assert "holds no manifest.json" in capsys.readouterr().err
    assert calls == []


def test_interrupted_sweep_resumes_to_the_uninterrupted_result(tmp_path, monkeypatch, capsys):
    args = [*SWEEP, "--seeds", "3", "--out", "a"]
    proc, err, seconds, _ = _start_and_interrupt(tmp_path, args)
    assert proc.returncode == 130, err
    assert seconds < 5.0  # the running episode (~0.6 s) is finished first
    resume = (
        "pedmpc scenario sweep --scenarios sidewalk_walkers --seeds 3 --seed0 0 "
        "--predictor none,cv --workers 1 --no-progress --out a --resume"
    )
    assert f"resume with: {resume}" in err and "interrupted: " in err
    folder = tmp_path / "a"
    manifest = json.loads((folder / MANIFEST).read_text())
    assert manifest["status"] == "interrupted" and manifest["tasks"] == 7
    done = len(EpisodeStore(folder / EPISODES).finished())
    assert 1 <= done < 7 and f"interrupted: {done} of 7 episodes done" in err
    assert not (folder / "table.md").exists()

    monkeypatch.chdir(tmp_path)
    assert main(resume.split()[1:]) == 0
    assert main([*SWEEP, "--seeds", "3", "--out", "b"]) == 0  # uninterrupted
    assert f"({done} already done)" in capsys.readouterr().err
    resumed = json.loads((folder / MANIFEST).read_text())
    assert resumed["status"] == "complete" and resumed["episodes_done"] == 7
    assert [r["status"] for r in resumed["runs"]] == ["interrupted", "complete"]
    assert len((folder / EPISODES).read_text().splitlines()) == 7  # nothing ran twice
    assert _rows(folder) == _rows(tmp_path / "b")
    assert _table(folder) == _table(tmp_path / "b")
    assert _summary(folder) == _summary(tmp_path / "b")


@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="needs Linux /proc")
def test_ctrl_c_terminates_the_worker_pool(tmp_path):
    args = [*SWEEP, "--seeds", "3", "--out", "a", "--workers", "2"]
    proc, err, seconds, workers = _start_and_interrupt(tmp_path, args)
    assert proc.returncode == 130, err
    assert seconds < 3.0  # running episodes are not waited for
    assert "--workers 2 --no-progress --out a --resume" in err
    assert len(workers) >= 2
    assert [pid for pid in workers if _running(pid)] == []
    assert json.loads((tmp_path / "a" / MANIFEST).read_text())["status"] == "interrupted"
    assert len(EpisodeStore(tmp_path / "a" / EPISODES).rows()) >= 1


def test_failed_episode_is_recorded_and_the_sweep_goes_on(tmp_path, monkeypatch, capsys):
    import scenarios.sweep

    real = scenarios.sweep.run_one

    def flaky(scenario, predictor, seed, planner_options=None):
        if seed == 1:
            raise RuntimeError("solver exploded")
        return real(scenario, predictor, seed, planner_options)

    monkeypatch.setattr(scenarios.sweep, "run_one", flaky)
    out = tmp_path / "s"
    args = [*SWEEP, "--predictor", "none", "--seeds", "3", "--out", str(out)]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert "1 of 4 episodes failed" in err and "seed 1: RuntimeError: solver exploded" in err
    rows = EpisodeStore(out / EPISODES).rows()
    assert sorted(
        (r["seed"], r["status"])
        for r in rows.values()
        if r["predictor"] == "none" and r["scenario"] == "sidewalk_walkers"
    ) == [(0, "ok"), (1, "error"), (2, "ok")]
    failed = next(r for r in rows.values() if r["status"] == "error")
    assert failed["error"] == "RuntimeError: solver exploded"
    summary = json.loads((out / "sweep.json").read_text())["summary"][0]
    assert summary["episodes"] == 2 and summary["errors"] == 1
    assert json.loads((out / MANIFEST).read_text())["errors"] == 1
    monkeypatch.setattr(scenarios.sweep, "run_one", real)  # --resume runs the failed one again
    assert main([*args, "--resume"]) == 0
    assert json.loads((out / "sweep.json").read_text())["summary"][0]["errors"] == 0
    assert "(3 already done)" in capsys.readouterr().err


def test_a_plain_sweep_streams_its_rows_and_never_holds_them(tmp_path, monkeypatch):
    """The command's sweep reads its rows back one at a time: the store's whole-file readers
    (a dict of every row) are never called, and the files are those of the in-memory path."""
    from scenarios.sweep import split_references, summarize, write_results

    def refuse(self, *args, **kwargs):
        raise AssertionError("a plain sweep must not read every row into memory")

    rows = EpisodeStore.rows
    monkeypatch.setattr(EpisodeStore, "rows", refuse)
    monkeypatch.setattr(EpisodeStore, "finished", refuse)
    out = tmp_path / "s"
    assert main([*SWEEP, "--seeds", "2", "--out", str(out)]) == 0
    monkeypatch.setattr(EpisodeStore, "rows", rows)
    tasks = sweep_tasks([load_scenario("sidewalk_walkers")], ["none", "cv"], range(2))
    stored = EpisodeStore(out / EPISODES).rows()
    episodes, empty = split_references([stored[t.key] for t in tasks])
    summary, per = summarize(episodes, empty), summarize(episodes, empty, by_scenario=True)
    meta = json.loads((out / "sweep.json").read_text())["meta"]
    write_results(tmp_path / "memory", episodes, summary, per, empty, meta)
    for name in ("episodes.csv", "summary.csv", "sweep.json"):
        assert (out / name).read_text() == (tmp_path / "memory" / name).read_text(), name


def test_keyboard_interrupt_is_not_a_failed_episode(tmp_path, monkeypatch):
    import scenarios.sweep
    from scenarios.sweep import SweepInterrupted, run_sweep

    def fake(scenario, predictor, seed, planner_options=None):
        if seed == 2:
            raise KeyboardInterrupt
        return {"scenario": scenario.name, "predictor": predictor, "seed": seed, "time_to_goal": 10.0}

    monkeypatch.setattr(scenarios.sweep, "run_one", fake)
    sc = load_scenario("sidewalk_walkers")
    with pytest.raises(SweepInterrupted) as info:
        run_sweep([sc], ["none"], [0, 1, 2, 3], progress=False, stream_to=tmp_path / EPISODES)
    assert [r["seed"] for r in info.value.rows] == [0, 1] and info.value.total == 5
    assert [r["status"] for r in EpisodeStore(tmp_path / EPISODES).rows().values()] == ["ok"] * 2


def test_resume_refuses_another_sweep(tmp_path, capsys):
    path = tmp_path / "walkers.toml"
    text = (library_dir() / "sidewalk_walkers.toml").read_text()
    path.write_text(text)
    out = tmp_path / "s"

    def sweep(seeds: str = "1", predictor: str = "none", *extra: str) -> int:
        return main(
            [
                "scenario",
                "sweep",
                "--scenarios",
                str(path),
                "--predictor",
                predictor,
                "--seeds",
                seeds,
                "--workers",
                "1",
                "--no-progress",
                "--out",
                str(out),
                *extra,
            ]
        )

    assert sweep() == 0
    before = _snapshot(out)
    capsys.readouterr()
    assert sweep("2", "none", "--resume") == 2
    err = capsys.readouterr().err
    assert "'seeds' differs" in err and "seeds 0..0 (1)" in err and "seeds 0..1 (2)" in err
    assert sweep("1", "none,cv", "--resume") == 2
    assert "'predictors' differs" in capsys.readouterr().err
    path.write_text(text.replace("duration = 15.0", "duration = 16.0"))
    assert sweep("1", "none", "--resume") == 2
    err = capsys.readouterr().err
    assert "'scenarios'" in err and "scenario 'walkers' changed" in err
    assert _snapshot(out) == before


def test_existing_results_are_never_replaced_silently(tmp_path, monkeypatch, capsys):
    out = tmp_path / "s"
    out.mkdir()
    (out / MANIFEST).write_text("{}")
    (out / EPISODES).write_text('{"key": "old"}\n')
    before = _snapshot(out)
    args = [*SWEEP, "--predictor", "none", "--seeds", "1"]
    assert main([*args, "--out", str(out)]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert _snapshot(out) == before
    monkeypatch.chdir(tmp_path)  # the default folder moves on to a fresh numbered one
    default = tmp_path / "out" / "sweep"
    default.mkdir(parents=True)
    (default / EPISODES).write_text("old\n")
    assert main(args) == 0
    assert (default / EPISODES).read_text() == "old\n"
    assert len(EpisodeStore(tmp_path / "out" / "sweep-2" / EPISODES).finished()) == 2
    assert main([*args, "--out", str(out), "--overwrite"]) == 0  # starts again
    assert "old" not in EpisodeStore(out / EPISODES).rows() and len(_rows(out)) == 2
    assert json.loads((out / MANIFEST).read_text())["status"] == "complete"


def test_store_ignores_and_cuts_a_half_written_line(tmp_path):
    store = EpisodeStore(tmp_path / EPISODES)
    store.append({"key": "a", "status": "ok", "x": float("inf")})
    store.append({"key": "b", "status": "error", "error": "E: e"})
    store.close()
    with store.path.open("a") as fh:
        fh.write('{"key": "c", "stat')  # a crash in the middle of a line
    assert sorted(store.rows()) == ["a", "b"] and store.rows()["a"]["x"] == float("inf")
    assert sorted(store.finished()) == ["a"]  # failed tasks are run again on --resume
    with store:
        store.append({"key": "d", "status": "ok"})
    assert store.path.read_text().splitlines()[-1] == '{"key":"d","status":"ok"}'
    assert sorted(store.rows()) == ["a", "b", "d"]


def test_task_keys_are_stable_and_unique():
    sc = load_scenario("sidewalk_walkers")
    tasks = sweep_tasks([sc], ["none", "cv"], range(3), {"confidence": 0.95})
    keys = [t.key for t in tasks]
    assert len(set(keys)) == len(keys) == 7
    assert keys[0] == '["sidewalk_walkers","none",0,{"confidence":0.95}]'
    assert keys[-1] == '["sidewalk_walkers[empty]","none",0,{"confidence":0.95}]'
    assert tasks[-1].is_reference and not tasks[0].is_reference
    with pytest.raises(OutputError, match="holds no manifest.json"):
        from scenarios.sweep_store import read_manifest

        read_manifest(Path("/nonexistent"))


def test_scenario_hash_is_stable_across_releases() -> None:
    """A sweep started by an earlier version resumes: library scenario hashes are pinned."""
    from scenarios.spec import load_scenario
    from scenarios.sweep_store import scenario_hash

    pinned = {
        "crossing_straight": "ebafb6c2e3932de5",
        "jaywalker": "7de6d403dff1055a",
        "empty": "d8a91b0c75d0b4aa",
    }
    assert {name: scenario_hash(load_scenario(name)) for name in pinned} == pinned
