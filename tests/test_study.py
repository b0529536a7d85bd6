"""fleet study: paths, the study file, points and seeds, rows against fleet sim alone, resume, failures, results, the CLI."""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from fleet.cli import app
from fleet.deploy.generate import dump_toml
from fleet.study import ResultsWriter, StudyError, open_study, parse_study, read_results, run_study, study_schema
from fleet.study.execute import Task, execute
from fleet.study.paths import PathError, set_path
from fleet.study.points import replicate_seed
from fleet.study.results import ResultsError
from fleet.study.runners import SerialRunner

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()


def write_study(folder: Path, body: str, base: str = "triangle.toml", duration: float = 4.0) -> Path:
    """A study file beside a short copy of a shipped config."""
    data = tomllib.loads((ROOT / "configs" / base).read_text())
    data["run"]["duration"] = duration
    (folder / base).write_text(dump_toml(data))
    path = folder / "study.toml"
    path.write_text(f'[study]\nbase = "{base}"\n' + body)
    return path


# paths


def test_a_path_sets_nested_fields_creates_tables_and_appends_one_list_item() -> None:
    data: dict = {"run": {"dt": 0.01}, "faults": []}
    set_path(data, "run.dt", 0.02)
    set_path(data, "links.delay_compensation", True)
    set_path(data, "faults.0.link", "*->v3")
    set_path(data, "faults.0.delay_ms", 50)
    assert data == {"run": {"dt": 0.02}, "links": {"delay_compensation": True}, "faults": [{"link": "*->v3", "delay_ms": 50}]}


@pytest.mark.parametrize(("path", "words"), [
    ("faults.2.delay_ms", "has 0 item(s): index 2"),
    ("run.dt.x", "run.dt is a value"),
    ("run.0", "run is a table, not a list"),
    ("run..dt", "an empty step"),
])
def test_a_path_that_leads_nowhere_is_named(path: str, words: str) -> None:
    with pytest.raises(PathError) as caught:
        set_path({"run": {"dt": 0.01}, "faults": []}, path, 1)
    assert path in str(caught.value) and words in str(caught.value)


# the study file


@pytest.mark.parametrize(("table", "words"), [
    ({"base": "a.toml", "sedes": 3}, "study.sedes: unknown field"),
    ({"base": "a.toml", "grid": {"run.dt": []}}, "'run.dt' has no values"),
    ({"base": "a.toml", "random": {"run.dt": {"low": 0.02, "high": 0.01}}}, "high (0.01) must be above low (0.02)"),
    ({"base": "a.toml", "random": {"run.dt": {"low": 0.01, "high": 0.02}}}, "give samples = N"),
    ({"grid": {"run.dt": [0.01]}}, "needs a base config"),
    ({"base": "a.toml", "grid": {"tree.vehicles": [3]}}, "need a generated tree"),
    ({"base": "a.toml", "seeds": 0}, "study.seeds"),
    ({"base": "a.toml", "grid": {"run.dt": [0.01]}, "fixed": {"run.dt": 0.02}}, "run.dt: varied twice"),
    ({"base": "a.toml", "seeds": "x"}, "study.seeds: Input should be a valid integer"),
    ({"base": "a.toml", "grid": {"run.dt": 5}}, "study.grid.'run.dt': Input should be a valid list"),
    ({"base": "a.toml", "random": {"samples": 2, "run.dt": {"low": 1}}}, "study.random.'run.dt'.high: Field required"),
    ({"base": "a.toml", "random": {"samples": 0, "run.dt": {"low": 1, "high": 2}}}, "study.random.samples: Input should be greater"),
])
def test_a_bad_study_file_is_named(table: dict, words: str) -> None:
    with pytest.raises(StudyError) as caught:
        parse_study({"study": table})
    assert words in str(caught.value)


def test_the_grid_is_the_full_product_and_random_draws_follow_their_seed(tmp_path: Path) -> None:
    path = write_study(tmp_path, 'seeds = 2\n[study.grid]\n"faults.0.delay_ms" = [0, 50, 100]\n"links.delay_compensation" = [false, true]\n'
                                 '[study.fixed]\n"faults.0.link" = "*->v3"\n'
                                 '[study.random]\nsamples = 4\nseed = 7\n"controller.c1" = { low = 0.3, high = 1.5 }\n'
                                 '"controller.c2" = { low = 0.1, high = 1.0, log = true }\n"run.control_rate" = [10.0, 20.0]\n')
    study = open_study(path)
    points = list(study.points())
    assert study.n_points == len(points) == 3 * 2 * 4 and study.n_runs == 48
    assert [(p["faults.0.delay_ms"], p["links.delay_compensation"]) for p in points[:6]] == \
        [(0, False), (0, True), (50, False), (50, True), (100, False), (100, True)]
    draws = [(p["controller.c1"], p["controller.c2"], p["run.control_rate"]) for p in points[::6]]
    assert len(set(draws)) == 4
    assert all(0.3 <= c1 <= 1.5 and 0.1 <= c2 <= 1.0 and rate in (10.0, 20.0) for c1, c2, rate in draws)
    assert [(p["controller.c1"], p["controller.c2"]) for p in open_study(path).points()] == [(p["controller.c1"], p["controller.c2"]) for p in points]
    shape = study.validate()
    assert shape.vehicles == ("v1", "v2", "v3") and shape.links == ("r->v1", "r->v2", "v1->v3", "v2->v3")


def test_every_random_draw_of_a_replicate_derives_from_its_seed(tmp_path: Path) -> None:
    path = write_study(tmp_path, 'seeds = [0, 1]\n[study.fixed]\n"faults.0.link" = "v1->v3"\n"faults.0.drop" = 0.2\n'
                                 '"faults.1.link" = "v2->v3"\n"faults.1.drop" = 0.2\n"faults.1.seed" = 5\n')
    study = open_study(path)
    runs = list(study.runs())
    assert [[f["seed"] for f in run.data["faults"]] for run in runs] == [[replicate_seed(0, 0), 5], [replicate_seed(1, 0), 5]]
    assert replicate_seed(0, 0) != replicate_seed(1, 0) != replicate_seed(1, 1)
    assert runs[0].config_hash != runs[1].config_hash
    assert open_study(path).run(runs[1].point, 1).config_hash == runs[1].config_hash  # the same point and seed: the same run


def test_every_point_is_validated_before_anything_runs_and_a_bad_one_is_named(tmp_path: Path) -> None:
    path = write_study(tmp_path, '[study.grid]\n"faults.0.link" = ["*->v3"]\n"faults.0.delay_ms" = [0, -5]\n')
    with pytest.raises(StudyError) as caught:
        open_study(path).validate()
    assert 'faults.0.delay_ms = -5' in str(caught.value) and "faults[0].delay_ms" in str(caught.value)
    missing = write_study(tmp_path, '[study.grid]\nbase = ["triangle.toml", "nowhere.toml"]\n')
    with pytest.raises(StudyError, match="base 'nowhere.toml': no such config"):
        open_study(missing).validate()


def test_a_tree_study_varies_the_size_and_the_depth(tmp_path: Path) -> None:
    path = tmp_path / "tree.toml"
    path.write_text('[study]\ntree = { branching = 2 }\n[study.grid]\n"tree.depth" = [1, 3]\n"run.duration" = [2.0]\n')
    study = open_study(path)
    assert [len(study.config(run).graph.vehicles) for run in study.runs()] == [2, 14]


# runs and rows


def small_study(tmp_path: Path, seeds: int = 1, delays: str = "[0, 100]") -> Path:
    return write_study(tmp_path, f'seeds = {seeds}\n[study.fixed]\n"faults.0.link" = "*->v3"\n"faults.0.drop" = 0.2\n'
                                 f'[study.grid]\n"faults.0.delay_ms" = {delays}\n')


def run_small(tmp_path: Path, study_path: Path, out: Path, resume: bool = False) -> tuple:
    study = open_study(study_path)
    schema = study_schema(study, study.validate())
    results = ResultsWriter(out, schema, resume=resume)
    from fleet.study import finished

    skip = frozenset(finished(out, "sim")) if resume else frozenset()
    try:
        tally = run_study(study, SerialRunner(), results, skip=skip)
    finally:
        results.close()
    return study, tally


def test_a_row_is_what_fleet_sim_alone_reports_for_the_same_config(tmp_path: Path) -> None:
    study_path = small_study(tmp_path, seeds=2)
    out = tmp_path / "results.parquet"
    study, tally = run_small(tmp_path, study_path, out)
    assert (tally.done, tally.failed) == (4, 0)
    rows = read_results(out).to_pylist()
    assert len(rows) == 4 and {r["status"] for r in rows} == {"ok"}
    chosen = next(r for r in rows if r["faults.0.delay_ms"] == 100 and r["seed"] == 1)
    run = study.run({"faults.0.delay_ms": 100}, 1)
    assert run.config_hash == chosen["config_hash"]
    config = tmp_path / "alone.toml"
    config.write_text(dump_toml(run.data))
    assert runner.invoke(app, ["sim", str(config), "--out", str(tmp_path / "alone.mcap"), "-q"]).exit_code == 0
    shown = runner.invoke(app, ["report", str(tmp_path / "alone.mcap"), "--json"])
    alone = {v["name"]: v for v in json.loads(shown.output)["vehicles"]}
    for name in ("v1", "v2", "v3"):
        assert chosen[f"final_formation_error.{name}"] == alone[name]["final_formation_error"]
        assert chosen[f"max_formation_error_last_10pct.{name}"] == alone[name]["max_formation_error_last_10pct"]
    assert chosen["max_final_formation_error"] == max(v["final_formation_error"] for v in alone.values())
    # the faults it met: v3's links 100 ms late and about a fifth lost; the others clean
    assert chosen["latency_p50_ms.v1->v3"] == pytest.approx(100.0) and 0.1 < chosen["loss.v1->v3"] < 0.3
    assert chosen["latency_p50_ms.r->v1"] == 0.0 and chosen["loss.r->v1"] == 0.0
    other = next(r for r in rows if r["faults.0.delay_ms"] == 100 and r["seed"] == 0)
    assert other["loss.v1->v3"] != chosen["loss.v1->v3"]  # another replicate: other draws


def test_resume_runs_only_what_is_not_there(tmp_path: Path) -> None:
    out = tmp_path / "results.parquet"
    run_small(tmp_path, small_study(tmp_path, delays="[0, 100]"), out)
    first = read_results(out).to_pylist()
    with pytest.raises(ResultsError, match="--resume to go on with it"):
        ResultsWriter(out, pq.read_schema(out))
    _, tally = run_small(tmp_path, small_study(tmp_path, delays="[0, 100, 200]"), out, resume=True)
    assert (tally.skipped, tally.done) == (2, 1)
    rows = read_results(out).to_pylist()
    assert sorted(r["faults.0.delay_ms"] for r in rows) == [0, 100, 200]
    assert rows[:2] == first


def test_a_killed_study_keeps_its_rows_and_resume_merges_them(tmp_path: Path) -> None:
    study_path = small_study(tmp_path, delays="[0, 100, 200]")
    study = open_study(study_path)
    out = tmp_path / "results.parquet"
    writer = ResultsWriter(out, study_schema(study, study.validate()), batch=1)
    rows = SerialRunner().map_unordered(__import__("fleet.study", fromlist=["study_tasks"]).study_tasks(study, "sim"))
    writer.add(next(rows))
    writer.add(next(rows))  # ... and the process dies here: no close
    assert not out.exists() and len(read_results(out)) == 2
    _, tally = run_small(tmp_path, study_path, out, resume=True)
    assert (tally.skipped, tally.done) == (2, 1) and len(read_results(out)) == 3 and not (tmp_path / "results.parquet.parts").exists()


def test_a_failing_run_is_a_row_with_its_status_not_the_end_of_the_study(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    study_path = write_study(tmp_path, '[study.grid]\n"controller.c1" = [0.6, 1.2]\n"run.divergence" = [1000.0, 0.5]\n')
    out = tmp_path / "results.parquet"
    _, tally = run_small(tmp_path, study_path, out)
    rows = read_results(out).to_pylist()
    assert tally.done == 4 and tally.failed == 2
    diverged = [r for r in rows if r["run.divergence"] == 0.5]
    assert all(r["status"] == "failed" and r["error"].startswith("diverged") for r in diverged)
    assert all(r["status"] == "ok" and r["error"] == "" for r in rows if r["run.divergence"] == 1000.0)
    assert all(math.isfinite(r["final_formation_error.v3"]) for r in diverged)  # the figures of what it did

    from fleet.study import execute as executing

    def broken(config: object, out: Path) -> tuple:
        raise RuntimeError("the disk is full")

    monkeypatch.setattr(executing, "_simulate", broken)
    task = Task(open_study(study_path).run({"controller.c1": 0.6, "run.divergence": 1000.0}, 0).data, {"controller.c1": 0.6}, 0, "h")
    failed = execute(task)
    assert (failed["status"], failed["error"]) == ("failed", "RuntimeError: the disk is full")


def test_keep_logs_keeps_each_runs_log_by_its_hash(tmp_path: Path) -> None:
    study = open_study(small_study(tmp_path, delays="[0]"))
    run = next(study.runs())
    logs = tmp_path / "logs"
    logs.mkdir()
    row = execute(Task(run.data, run.point, run.seed, run.config_hash, "sim", str(logs)))
    assert row["status"] == "ok" and [p.name for p in logs.iterdir()] == [f"run-{run.config_hash[:16]}.mcap"]


# the command line


def test_the_command_runs_a_study_and_table_and_plot_read_it(tmp_path: Path) -> None:
    study_path = small_study(tmp_path, seeds=2)
    out = tmp_path / "results.parquet"
    result = runner.invoke(app, ["study", str(study_path), "--out", str(out), "--workers", "1", "-q"])
    assert result.exit_code == 0, result.output
    assert "2 point(s) x 2 seed(s) = 4 run(s)" in result.output and f"wrote {out}: 4 run(s), 0 failed" in result.output
    again = runner.invoke(app, ["study", str(study_path), "--out", str(out), "--workers", "1", "-q"])
    assert again.exit_code == 2 and "--resume to go on with it" in again.output
    resumed = runner.invoke(app, ["study", str(study_path), "--out", str(out), "--workers", "1", "-q", "--resume"])
    assert resumed.exit_code == 0 and "0 run(s), 0 failed, 4 already there" in resumed.output
    shown = runner.invoke(app, ["study", "table", str(out), "--x", "faults.0.delay_ms", "--y", "final_formation_error.v3", "--json"])
    lines = [json.loads(line) for line in shown.output.splitlines()]
    assert [(line["faults.0.delay_ms"], line["runs"]) for line in lines] == [(0, 2), (100, 2)]
    rows = read_results(out).to_pylist()
    errors_at_0 = sorted(r["final_formation_error.v3"] for r in rows if r["faults.0.delay_ms"] == 0)
    assert lines[0]["median"] == pytest.approx(sum(errors_at_0) / 2)
    figure = tmp_path / "study.png"
    drawn = runner.invoke(app, ["study", "plot", str(out), "--x", "faults.0.delay_ms", "--out", str(figure)])
    assert drawn.exit_code == 0 and figure.stat().st_size > 10_000


@pytest.mark.parametrize(("argv", "words"), [
    (["study", "nowhere.toml", "--out", "r.parquet"], "nowhere.toml: no such file"),
    (["study", "STUDY", "--out", "r.parquet", "--workers", "0"], "--workers"),
    (["study", "STUDY", "--out", "r.parquet", "--workers", "2", "--scheduler", "tcp://x:1"], "give one"),
    (["study", "STUDY", "--out", "r.parquet", "--scheduler", "x:8786"], "expected an address such as tcp://HOST:8786"),
    (["study", "STUDY", "--out", "r.parquet", "--runner", "ros"], "--runner"),
    (["study", "table", "RESULTS", "--x", "faults.0.delay_ms"], "no such results"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path: Path, argv: list[str], words: str) -> None:
    study_path = small_study(tmp_path)
    argv = [str(study_path) if a == "STUDY" else str(tmp_path / "none.parquet") if a == "RESULTS" else a for a in argv]
    result = runner.invoke(app, argv)
    assert result.exit_code == 2, result.output
    assert words in result.output and "Traceback" not in result.output


def test_check_validates_every_point_and_runs_nothing(tmp_path: Path) -> None:
    out = tmp_path / "r.parquet"
    result = runner.invoke(app, ["study", str(small_study(tmp_path)), "--out", str(out), "--check"])
    assert result.exit_code == 0 and "every point is valid" in result.output and not out.exists()
    bad = write_study(tmp_path, '[study.grid]\n"controler.c1" = [0.6]\n')
    result = runner.invoke(app, ["study", str(bad), "--out", str(out), "--check"])
    assert result.exit_code == 2 and "controler" in result.output and "controller" in result.output


@pytest.mark.slow
def test_the_up_runner_runs_each_point_as_a_real_fleet_up_and_agrees_with_the_simulator(tmp_path: Path) -> None:
    study_path = write_study(tmp_path, '[study.fixed]\n"faults.0.link" = "*->v3"\n[study.grid]\n"faults.0.delay_ms" = [0, 200]\n',
                             duration=8.0)
    out = {}
    for kind in ("sim", "up"):
        out[kind] = tmp_path / f"{kind}.parquet"
        result = runner.invoke(app, ["study", str(study_path), "--out", str(out[kind]), "--workers", "1", "--runner", kind, "-q"])
        assert result.exit_code == 0, result.output
    sim = {r["faults.0.delay_ms"]: r for r in read_results(out["sim"]).to_pylist()}
    up = {r["faults.0.delay_ms"]: r for r in read_results(out["up"]).to_pylist()}
    assert {r["runner"] for r in up.values()} == {"up"} and {r["status"] for r in up.values()} == {"ok"}
    for delay in (0, 200):
        assert sim[delay]["config_hash"] == up[delay]["config_hash"]  # the same runs
        for name in ("v1", "v2", "v3"):
            assert up[delay][f"final_formation_error.{name}"] == pytest.approx(sim[delay][f"final_formation_error.{name}"], abs=0.1, rel=0.2)
    # the real links: measured on the wire, the injected 200 ms among it
    assert 200.0 <= up[200]["latency_p50_ms.v1->v3"] < 260.0 and up[0]["latency_p50_ms.v1->v3"] < 50.0
    assert up[200]["loss.v1->v3"] < 0.05


def test_the_shipped_studies_are_valid() -> None:
    for path in sorted((ROOT / "configs" / "studies").glob("*.toml")):
        study = open_study(path)
        assert study.validate().vehicles == ("v1", "v2", "v3") and study.n_runs >= 6, path


def test_a_list_of_bases_varies_the_fleet_and_safety_and_limits_have_their_columns(tmp_path: Path) -> None:
    for base in ("triangle.toml", "pass_safety.toml", "paper_example1.toml"):
        data = tomllib.loads((ROOT / "configs" / base).read_text())
        data["run"]["duration"] = 6.0
        (tmp_path / base).write_text(dump_toml(data))
    path = tmp_path / "bases.toml"
    path.write_text('[study]\n[study.grid]\nbase = ["triangle.toml", "pass_safety.toml", "paper_example1.toml"]\n')
    out = tmp_path / "results.parquet"
    _, tally = run_small(tmp_path, path, out)
    assert (tally.done, tally.failed) == (3, 0)
    rows = {r["base"]: r for r in read_results(out).to_pylist()}
    from fleet.analysis import closest_approaches, load_run, saturated_time

    study = open_study(path)
    run = study.run({"base": "pass_safety.toml"}, 0)
    log = tmp_path / "pass.mcap"
    config = tmp_path / "pass.toml"
    config.write_text(dump_toml(run.data))
    assert runner.invoke(app, ["sim", str(config), "--out", str(log), "-q"]).exit_code == 0
    alone = load_run(log)
    safe = rows["pass_safety.toml"]
    assert safe["closest_approach"] == closest_approaches(alone)[0].distance > 0
    assert [safe[f"saturated_time.{name}"] for name in ("v1", "v2", "v3")] == [saturated_time(alone)[name] for name in ("v1", "v2", "v3")]
    # the columns are the union of the fleets': a fleet's absent vehicles and its absent tables are null
    paper = rows["paper_example1.toml"]
    paper_names = set(open_study(path).config(study.run({"base": "paper_example1.toml"}, 0)).graph.vehicles)
    assert all(paper[f"final_formation_error.{name}"] is None for name in {"v1", "v2", "v3"} - paper_names)
    assert paper["closest_approach"] is None and rows["triangle.toml"]["saturated_time.v1"] is None


@pytest.mark.slow
@pytest.mark.parametrize("workers", ["1", "2"])
def test_ctrl_c_keeps_every_row_so_far_and_resume_goes_on(tmp_path: Path, workers: str) -> None:
    import os
    import signal
    import subprocess
    import sys
    import time

    # 20 runs of about a second: a part is written 5 s in, long before the end
    study_path = write_study(tmp_path, 'seeds = 10\n[study.fixed]\n"faults.0.link" = "*->v3"\n"faults.0.drop" = 0.1\n'
                                       '[study.grid]\n"controller.c1" = [0.6, 1.2]\n', duration=40.0)
    out = tmp_path / "results.parquet"
    argv = [sys.executable, "-m", "fleet", "study", str(study_path), "--out", str(out), "--workers", workers, "-q"]
    process = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        parts = tmp_path / "results.parquet.parts"
        deadline = time.monotonic() + 120
        while not any(parts.glob("part-*.parquet")) and time.monotonic() < deadline and process.poll() is None:
            time.sleep(0.05)
        assert any(parts.glob("part-*.parquet")), "no part written"
        os.killpg(process.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the study and its local workers
        stdout, stderr = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == 130, stdout + stderr
    kept = len(read_results(out))
    assert 1 <= kept < 20 and f"stopped: {kept} row(s) in {out}" in stderr and "Traceback" not in stderr
    assert not (tmp_path / "results.parquet.parts").exists()
    resumed = runner.invoke(app, ["study", str(study_path), "--out", str(out), "--workers", "1", "-q", "--resume"])
    assert resumed.exit_code == 0 and f"{20 - kept} run(s), 0 failed, {kept} already there" in resumed.output
    assert len(read_results(out)) == 20 and len(set(read_results(out).column("config_hash").to_pylist())) == 20


def test_a_study_that_wrote_nothing_leaves_no_file(tmp_path: Path) -> None:
    study = open_study(small_study(tmp_path))
    out = tmp_path / "results.parquet"
    ResultsWriter(out, study_schema(study, study.validate())).close()
    assert not out.exists() and not (tmp_path / "results.parquet.parts").exists()


def test_without_a_terminal_progress_is_a_line_of_runs_done_failed_and_time_left(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from fleet.cli import study as study_command

    monkeypatch.setattr(study_command, "PROGRESS_EVERY", 0.0)
    out = tmp_path / "results.parquet"
    result = runner.invoke(app, ["study", str(small_study(tmp_path, seeds=2)), "--out", str(out), "--workers", "1"])
    assert result.exit_code == 0, result.output
    lines = [line for line in result.output.splitlines() if line.startswith("runs ")]
    assert [line.split(",")[0] for line in lines] == ["runs 1/4", "runs 2/4", "runs 3/4", "runs 4/4"]
    assert lines[0].endswith("s left") and "0 failed" in lines[-1] and lines[-1].endswith("0 s left")


def test_the_commands_runner_choices_are_the_studys() -> None:
    from fleet.cli.study import Runner
    from fleet.study.execute import RUNNERS

    assert tuple(r.value for r in Runner) == RUNNERS == ("sim", "up")
