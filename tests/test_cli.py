"""The fleet CLI end to end on real files (typer's CliRunner)."""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import numpy as np
import pytest
from conftest import CONFIGS, config_dict, diverging_config_dict
from test_config_validation import write_toml
from typer.testing import CliRunner

from fleet.cli import app

runner = CliRunner()


def _flat(output: str) -> str:
    return " ".join(output.split())


@pytest.mark.parametrize(
    "name, code", [("paper_example1", 0), ("paper_example2", 1), ("paper_example2_fixed", 0), ("triangle", 0)]
)
def test_check_exit_codes(name: str, code: int) -> None:
    result = runner.invoke(app, ["check", str(CONFIGS / f"{name}.toml")])
    assert result.exit_code == code, result.output
    assert "mu2(-L_G) =" in result.output


def test_check_names_vehicles_and_the_violated_inequality() -> None:
    result = runner.invoke(app, ["check", str(CONFIGS / "paper_example2.toml")])
    text = _flat(result.output)
    assert "mu2(-L_G) = -2" in text
    assert "printed bound (21): min(c1, c2) = 0.3 > mu2 = -2: holds" in text
    assert "corrected bound: min(c1, c2) = 0.3 > -mu2 = 2: fails" in text
    assert "not certified: v1, v2, v3" in text
    assert "needs min(c1, c2) = 0.3 > d_i = 2" in text  # v2's row


def test_check_warns_when_omega_r_is_not_persistently_exciting(tmp_path: Path) -> None:
    data = config_dict("paper_example1")
    data["reference"] = {"kind": "line", "start": [0, 0], "heading": 0.0, "speed": 2.0}
    result = runner.invoke(app, ["check", str(write_toml(data, tmp_path / "line.toml"))])
    assert result.exit_code == 0  # gains are certified; PE is a warning
    text = _flat(result.output)
    assert "= 0 rad²/s" in text and "FAILS" in text and "y_e need not converge" in text


def test_sim_report_export_plot(tmp_path: Path) -> None:
    log = tmp_path / "ex1.mcap"
    result = runner.invoke(app, ["sim", str(CONFIGS / "paper_example1.toml"), "--out", str(log), "--quiet"])
    assert result.exit_code == 0, result.output
    assert log.stat().st_size > 10_000

    report = runner.invoke(app, ["report", str(log), "--json"])
    assert report.exit_code == 0
    doc = json.loads(report.output)
    assert [v["name"] for v in doc["vehicles"]] == ["v1", "v2", "v3"]
    assert all(v["final_formation_error"] < 1e-3 for v in doc["vehicles"])
    assert all(v["max_formation_error_last_10pct"] >= v["final_formation_error"] for v in doc["vehicles"])

    table = runner.invoke(app, ["report", str(log)])
    assert table.exit_code == 0 and "v3" in table.output

    out_csv = tmp_path / "ex1.csv"
    exported = runner.invoke(app, ["export", str(log), "--csv", str(out_csv)])
    assert exported.exit_code == 0, exported.output
    with open(out_csv) as stream:
        rows = list(csv.reader(stream))
    assert rows[0] == ["t", "vehicle", "x", "y", "theta", "v", "omega", "xe", "ye", "thetae", "vr_hat", "omegar_hat"]
    assert len(rows) == 1 + 4 * 1001
    first = {row[1]: [float(x) for x in row[2:]] for row in rows[1:5]}
    assert rows[1][0] == "0.0" and set(first) == {"r", "v1", "v2", "v3"}
    np.testing.assert_allclose(first["v1"][:3], [-8.0, -9.0, 3 * np.pi / 5])
    np.testing.assert_allclose(first["r"], [-15.0, 0.0, np.pi / 2, 2.0, 0.2, 0.0, 0.0, 0.0, 2.0, 0.2], atol=1e-12)
    last = [row for row in rows if row[0] == "100.0"]
    assert len(last) == 4

    figure = tmp_path / "ex1.png"
    plotted = runner.invoke(app, ["plot", str(log), "--out", str(figure)])
    assert plotted.exit_code == 0, plotted.output
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and figure.stat().st_size > 50_000


def test_sim_warns_when_not_certified_runs_to_the_end_and_exits_1_once_an_error_passes_the_divergence_bound(tmp_path: Path) -> None:
    log = tmp_path / "ex2.mcap"
    result = runner.invoke(app, ["sim", str(CONFIGS / "paper_example2.toml"), "--out", str(log), "--quiet", "--duration", "20"])
    assert result.exit_code == 1
    assert "not certified, expect divergence" in _flat(result.output)
    assert "diverged: v2's formation error passed run.divergence = 1000 m" in _flat(result.output)
    doc = json.loads(runner.invoke(app, ["report", str(log), "--json"]).output)
    assert max(v["final_formation_error"] for v in doc["vehicles"]) > 1e6  # the whole run is in the log
    # a bound above what the run reaches: the same run exits 0
    data = config_dict("paper_example2")
    data["run"]["divergence"] = 1e15
    bounded = runner.invoke(app, ["sim", str(write_toml(data, tmp_path / "loose.toml")), "--out", str(tmp_path / "loose.mcap"), "-q",
                                  "--duration", "20"])
    assert bounded.exit_code == 0, bounded.output


def test_a_run_never_overwrites_a_log_without_force_and_names_its_own_log_without_out(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    log = tmp_path / "run.mcap"
    log.write_bytes(b"a log fleet up wrote")
    for command in ("sim", "up"):
        refused = runner.invoke(app, [command, str(CONFIGS / "triangle.toml"), "--out", str(log), "-q", "--duration", "1"])
        assert refused.exit_code == 2 and "exists; refusing to overwrite it" in _flat(refused.output), refused.output
        assert log.read_bytes() == b"a log fleet up wrote"
    forced = runner.invoke(app, ["sim", str(CONFIGS / "triangle.toml"), "--out", str(log), "-q", "--duration", "1", "--force"])
    assert forced.exit_code == 0 and log.read_bytes().startswith(b"\x89MCAP")
    named = runner.invoke(app, ["sim", str(CONFIGS / "triangle.toml"), "-q", "--duration", "1"])
    again = runner.invoke(app, ["sim", str(CONFIGS / "triangle.toml"), "-q", "--duration", "1"])
    written = sorted((tmp_path / "runs").glob("triangle-*.mcap"))
    assert named.exit_code == 0 and again.exit_code == 0 and len(written) == 2  # never the same name twice
    assert re.fullmatch(r"triangle-\d{8}-\d{6}(-2)?\.mcap", written[0].name)
    assert f"wrote runs/{written[0].name}" in named.output or f"wrote runs/{written[1].name}" in named.output


def test_outputs_into_a_missing_folder_and_endpoints_without_a_protocol_are_one_line_and_exit_2(tmp_path: Path) -> None:
    log = tmp_path / "tri.mcap"
    assert runner.invoke(app, ["sim", str(CONFIGS / "triangle.toml"), "--out", str(log), "-q", "--duration", "1"]).exit_code == 0
    missing = tmp_path / "no" / "such"
    for argv, flag in ((["plot", str(log), "--out", str(missing / "a.png")], "--out"), (["export", str(log), "--csv", str(missing / "a.csv")], "--csv"),
                       (["sim", str(CONFIGS / "triangle.toml"), "--out", str(missing / "a.mcap")], "--out"),
                       (["up", str(CONFIGS / "triangle.toml"), "--hub", "localhost:7447"], "--hub"),
                       (["router", "--hub", "localhost:7447"], "--hub"),
                       (["up", str(CONFIGS / "triangle.toml"), "--delay", "v1-v3=200ms"], "--delay"),
                       (["up", str(CONFIGS / "triangle.toml"), "--drop", "v1->v3=1.5"], "--drop")):
        outcome = runner.invoke(app, argv)
        lines = [line for line in outcome.output.splitlines() if line.strip()]
        assert outcome.exit_code == 2 and len(lines) == 1 and lines[0].startswith(f"error: {flag}"), (argv, outcome.output)
        assert "Traceback" not in outcome.output and "pydantic" not in outcome.output
    assert not missing.exists()


def test_config_values_are_strict_and_an_unknown_key_gets_a_suggestion(tmp_path: Path) -> None:
    data = config_dict("triangle")
    data["controller"]["c2"] = "0.3"
    outcome = runner.invoke(app, ["check", str(write_toml(data, tmp_path / "quoted.toml"))])
    assert outcome.exit_code == 2 and "controller.c2: Input should be a valid number" in _flat(outcome.output)
    data = config_dict("triangle")
    data["controller"]["c22"] = 0.3
    outcome = runner.invoke(app, ["check", str(write_toml(data, tmp_path / "typo.toml"))])
    assert outcome.exit_code == 2 and "controller.c22: unknown key; did you mean 'c2'?" in _flat(outcome.output)


def test_sim_is_deterministic_to_the_byte(tmp_path: Path) -> None:
    paths = [tmp_path / "a.mcap", tmp_path / "b.mcap"]
    for path in paths:
        assert runner.invoke(app, ["sim", str(CONFIGS / "triangle.toml"), "--out", str(path), "-q", "--duration", "3"]).exit_code == 0
    assert paths[0].read_bytes() == paths[1].read_bytes()


def test_sim_diverging_to_overflow_exits_1_and_keeps_the_log(tmp_path: Path) -> None:
    data = diverging_config_dict()
    log = tmp_path / "boom.mcap"
    result = runner.invoke(app, ["sim", str(write_toml(data, tmp_path / "boom.toml")), "--out", str(log), "-q"])
    assert result.exit_code == 1
    assert "diverged" in result.output
    assert runner.invoke(app, ["report", str(log), "--json"]).exit_code == 0


def test_sim_into_a_missing_directory_is_refused_before_it_runs_naming_the_log(tmp_path: Path) -> None:
    out = tmp_path / "no" / "such" / "run.mcap"
    result = runner.invoke(app, ["sim", str(CONFIGS / "triangle.toml"), "--out", str(out), "-q", "--duration", "2"])
    assert result.exit_code == 2  # bad input, named before any work
    assert f"--out {out}: no folder {out.parent}" in _flat(result.output) and "wrote" not in result.output


def test_bad_duration_and_bad_log_exit_2(tmp_path: Path) -> None:
    result = runner.invoke(app, ["sim", str(CONFIGS / "triangle.toml"), "--duration", "-1", "--out", str(tmp_path / "x.mcap")])
    assert result.exit_code == 2 and "--duration" in result.output and "run.duration" in result.output
    junk = tmp_path / "junk.mcap"
    junk.write_text("nope")
    for command in (["report", str(junk)], ["export", str(junk), "--csv", str(tmp_path / "o.csv")], ["plot", str(junk)]):
        result = runner.invoke(app, command)
        assert result.exit_code == 2, command
        assert "junk.mcap" in result.output
    assert runner.invoke(app, ["report", str(tmp_path / "missing.mcap")]).exit_code == 2


def test_agent_and_up_reject_bad_arguments() -> None:
    triangle = str(CONFIGS / "triangle.toml")
    result = runner.invoke(app, ["agent", "pilot", triangle])
    assert result.exit_code == 2 and "agent: Invalid value for 'role': Value error, 'pilot' is not one of 'world'" in _flat(result.output)
    assert len(result.output.strip().splitlines()) == 1
    result = runner.invoke(app, ["agent", "vehicle", triangle, "--vehicle", "v9"])
    assert result.exit_code == 2 and "--vehicle must name a vehicle" in _flat(result.output)
    result = runner.invoke(app, ["up", triangle, "--only", "world,v7"])
    assert result.exit_code == 2 and "--only: unknown role or vehicle v7" in _flat(result.output)
    result = runner.invoke(app, ["up", triangle, "--speed", "0"])
    assert result.exit_code == 2 and _flat(result.output) == "error: up: Invalid value for '--speed': must be > 0, got 0"
    result = runner.invoke(app, ["up", triangle, "--restarts", "-1"])
    assert result.exit_code == 2 and "'--restarts': Input should be greater than or equal to 0" in _flat(result.output)
    result = runner.invoke(app, ["up", triangle, "--bogus"])
    assert result.exit_code == 2 and _flat(result.output).startswith("error: up: No such option: --bogus")


def test_plot_marks_blackouts_and_lost_links(tmp_path: Path) -> None:
    data = config_dict("triangle")
    data["run"]["duration"] = 5.0
    data["faults"] = [{"link": "v1->v3", "blackout": [[1.0, 2.0]]}]
    log = tmp_path / "faults.mcap"
    assert runner.invoke(app, ["sim", str(write_toml(data, tmp_path / "f.toml")), "--out", str(log), "-q"]).exit_code == 0
    figure = tmp_path / "f.png"
    assert runner.invoke(app, ["plot", str(log), "--out", str(figure)]).exit_code == 0
    assert figure.stat().st_size > 50_000


def test_what_a_new_user_hits_first(tmp_path: Path) -> None:
    """The small things of a first session: clean help, --version, one clear line per mistake."""
    assert "<bool>" not in runner.invoke(app, ["report", "--help"]).output  # flags take no value
    version = runner.invoke(app, ["--version"])
    assert version.exit_code == 0 and version.output.startswith("fleet 0.")
    assert "130" in runner.invoke(app, ["--help"]).output  # Ctrl-C's exit code is documented
    log = tmp_path / "run.mcap"
    data = config_dict("triangle")
    data["run"]["duration"] = 2.0
    assert runner.invoke(app, ["sim", str(write_toml(data, tmp_path / "t.toml")), "--out", str(log), "-q"]).exit_code == 0
    bad_format = runner.invoke(app, ["plot", str(log), "--out", str(tmp_path / "x.jpgg")])
    assert bad_format.exit_code == 2 and "unknown figure format '.jpgg'" in _flat(bad_format.output)
    assert bad_format.exception is None or isinstance(bad_format.exception, SystemExit)
    assert not (tmp_path / "x.jpgg").exists()
    # replay --check of a sim log: nothing to check is invalid input, not a deviation
    replayed = runner.invoke(app, ["replay", str(log), "--check"])
    assert replayed.exit_code == 2 and "no decision records" in _flat(replayed.output)
    junk = tmp_path / "junk.txt"
    junk.write_text("hello")
    result = runner.invoke(app, ["report", str(junk)])
    assert result.exit_code == 2 and _flat(result.output).count("junk.txt") == 1
    result = runner.invoke(app, ["agent", "vehicle", str(CONFIGS / "triangle.toml")])
    assert result.exit_code == 2 and "none was given" in _flat(result.output) and "None" not in result.output


def test_a_log_being_written_is_never_opened_for_writing_again(tmp_path: Path) -> None:
    from mcap_writer import LogWriter

    from fleet.log.format import LogLocked

    log = tmp_path / "run.mcap"
    with LogWriter(log) as writer:
        writer.flush()
        size = log.stat().st_size
        with pytest.raises(LogLocked, match="being written by another run"):
            LogWriter(log)
        result = runner.invoke(app, ["sim", str(CONFIGS / "triangle.toml"), "--out", str(log), "--duration", "1", "-q"])
        assert result.exit_code == 2 and "being written by another run" in _flat(result.output)
        assert log.stat().st_size == size  # untouched
    LogWriter(log).close()  # free again once the writer is done


def test_check_names_kanayamas_law_and_its_condition() -> None:
    result = runner.invoke(app, ["check", str(CONFIGS / "line_kanayama.toml")])
    assert result.exit_code == 0, result.output
    assert "Kanayama" in result.output and "v_min = 1.5 m/s" in result.output
    assert "not needed by Kanayama's law" in result.output  # omega_r = 0: (8) fails, and does not matter


def test_a_big_fleets_report_is_a_summary_and_all_gives_every_row(tmp_path: Path) -> None:
    from fleet.deploy.generate import dump_toml, tree_config_data

    config = tmp_path / "tree30.toml"
    config.write_text(dump_toml(tree_config_data(30, duration=4.0, dt=0.01, log_rate=2.0)))
    log = tmp_path / "tree30.mcap"
    simulated = runner.invoke(app, ["sim", str(config), "-o", str(log), "-q"])
    assert simulated.exit_code == 0, simulated.output
    assert "the worst 10 of 30 vehicles" in simulated.output and "over all 30 vehicles" in simulated.output
    summary = runner.invoke(app, ["report", str(log)])
    shown = {f"v{k}" for k in range(1, 31) if f" v{k} " in summary.output}
    assert len(shown) == 10 and "median" in summary.output
    every = runner.invoke(app, ["report", str(log), "--all"])
    assert {f"v{k}" for k in range(1, 31) if f" v{k} " in every.output} == {f"v{k}" for k in range(1, 31)}
    rows = json.loads(runner.invoke(app, ["report", str(log), "--json"]).output)["vehicles"]
    assert len(rows) == 30
    worst = sorted(rows, key=lambda r: -r["final_formation_error"])[:10]
    assert {r["name"] for r in worst} == shown  # the summary's ten are the worst ten


@pytest.mark.parametrize("argv", [["report"], ["plot"], ["replay", "--check"], ["export", "--csv", "out.csv"]])
def test_a_log_command_names_what_it_got_instead_of_a_log(argv: list[str], tmp_path: Path) -> None:
    """A missing file, a directory or a config where a log belongs: exit 2, one line naming the path once."""
    config = CONFIGS / "triangle.toml"
    for given, says in ((tmp_path / "none.mcap", "no such file"), (tmp_path, "a directory, not a log"),
                        (config, "not an MCAP file")):
        result = runner.invoke(app, argv[:1] + [str(given)] + argv[1:])
        text = " ".join(result.output.split())
        assert result.exit_code == 2, (argv, given, result.output)
        assert says in text and text.count(str(given)) == 1, (argv, given, text)
        assert result.exception is None or isinstance(result.exception, SystemExit)


@pytest.mark.parametrize("detail, hinted", [
    ("t = 30 s, late ticks 0 of 601, max lag 3.2 ms", False),
    ("t = 30 s, late ticks 4 of 601, max lag 81.0 ms", True),
    ("t = 30 s, late ticks 4 of 601, max lag 81.0 ms, real-time", False),  # already real-time: no advice
    ("t = 30 s, late ticks 2 of 601", True),  # a log of before the lag was in it
])
def test_the_worlds_line_says_what_to_do_about_late_ticks(detail: str, hinted: bool) -> None:
    from fleet.cli.printing import world_line as _world_line

    line = _world_line(detail)
    assert line.startswith(f"world: {detail}")
    assert ("--world-rt-priority" in line) is hinted, line


def test_a_lone_vehicle_names_itself_and_a_client_without_a_router_gives_up_within_its_start_timeout(tmp_path: Path) -> None:
    import subprocess
    import sys
    import time

    from e2e import free_port

    hub = f"tcp/127.0.0.1:{free_port()}"
    for mode, expected, code in (("peer", "vehicle v1: never heard a world of run 'triangle' within 3 s", 1),
                                 ("client", f"cannot reach {hub}: no router or world answers there", 2)):
        began = time.monotonic()
        done = subprocess.run([sys.executable, "-m", "fleet", "agent", "vehicle", str(CONFIGS / "triangle.toml"), "--vehicle", "v1",
                               "--mode", mode, "--hub", hub, "--start-timeout", "3"], capture_output=True, text=True, timeout=60)
        took = time.monotonic() - began
        assert done.returncode == code and expected in " ".join(done.stderr.split()), (mode, done.stderr)
        assert took < 3.0 + 6.0, (mode, took)  # its start timeout and the start-up of a process, not Zenoh's own 15 s


def test_replay_check_of_a_sim_log_says_why_and_prints_no_empty_table(tmp_path: Path) -> None:
    log = tmp_path / "sim.mcap"
    assert runner.invoke(app, ["sim", str(CONFIGS / "triangle.toml"), "--out", str(log), "-q", "--duration", "1"]).exit_code == 0
    outcome = runner.invoke(app, ["replay", "--check", str(log)])
    lines = [line for line in outcome.output.splitlines() if line.strip()]
    assert outcome.exit_code == 2 and len(lines) == 1 and "no decision records" in lines[0], outcome.output


def test_hub_with_secrets_is_refused(tmp_path: Path) -> None:
    outcome = runner.invoke(app, ["up", str(CONFIGS / "triangle.toml"), "--secrets", str(tmp_path), "--hub", "tcp/127.0.0.1:7447"])
    assert outcome.exit_code == 2 and "--hub tcp/127.0.0.1:7447: a run with --secrets goes through the router" in _flat(outcome.output)


def test_a_process_that_died_silent_ends_its_line_without_a_dangling_colon() -> None:
    from agents.launcher import _how, _last_words

    assert f"process 'v1' (vehicle) {_how(-9)}" + _last_words("\n") == "process 'v1' (vehicle) was killed by signal 9"
    assert _last_words("Traceback: boom\n") == ": Traceback: boom"
