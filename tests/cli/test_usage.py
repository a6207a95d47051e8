"""Usage errors are exit 2 before any work (output paths, --timeout, --seed), help and version flags,
rich markup in help, fmt --check over many files, counterexample files only where asked, one TOML loader."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from fearl.cli.common import check_output_dir, check_output_path, check_usage
from fearl.cli.main import app
from fearl.errors import ErrorList, UsageError

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data"
SAFE, UNSAFE, SPEC = DATA / "tiny_safe.onnx", DATA / "tiny_unsafe.onnx", DATA / "tiny.spec"
VNN = DATA / "vnncomp" / "test"
runner = CliRunner()


def run(*args, application=app):
    return runner.invoke(application, [str(a) for a in args])


def usage_error(r, *words):
    assert r.exit_code == 2, (r.exit_code, r.output)
    assert "Traceback" not in r.output and r.exception is None or isinstance(r.exception, SystemExit)
    for w in words:
        assert w in r.stderr, (w, r.stderr)


# --- the helpers ------------------------------------------------------------------------
def test_check_output_path(tmp_path):
    (tmp_path / "f").write_text("")
    assert check_output_path(None, "--json") is None
    assert check_output_path(tmp_path / "new" / "deeper" / "r.json", "--json") == tmp_path / "new" / "deeper" / "r.json"
    assert check_output_path(tmp_path / "f", "--json") == tmp_path / "f"  # an existing file is overwritten
    with pytest.raises(UsageError, match="--json .*is a directory"):
        check_output_path(tmp_path, "--json")
    with pytest.raises(UsageError, match="is a file, not a folder"):
        check_output_path(tmp_path / "f" / "r.json", "--json")
    with pytest.raises(UsageError):
        check_output_path("-", "--json")
    assert str(check_output_path("-", "--json", allow_stdout=True)) == "-"
    with pytest.raises(UsageError, match="is a file; give a folder"):
        check_output_dir(tmp_path / "f", "--out")
    assert check_output_dir(tmp_path / "x" / "y", "--out") == tmp_path / "x" / "y"


def test_check_usage_reports_everything_at_once(tmp_path):
    with pytest.raises(ErrorList) as ei:
        check_usage(outputs=[("--json", tmp_path), ("--out", tmp_path / "a"), ("--plot", tmp_path / "a")],
                    timeout=float("inf"), seed=-1)
    text = str(ei.value)
    assert "--json" in text and "same file as --out" in text and "--timeout" in text and "--seed" in text
    assert len(ei.value.errors) == 4
    for bad in (float("nan"), 0, -3.0, True):
        with pytest.raises(UsageError):
            check_usage(timeout=bad)
    check_usage(timeout=0.5, seed=0)


# --- every command checks its output paths before any work -------------------------------
@pytest.mark.parametrize("argv, option", [
    (["verify", SAFE, SPEC, "--json", "{d}"], "--json"),
    (["verify", SAFE, SPEC, "-b", "eprove", "--out", "{d}"], "--out"),
    (["verify", SAFE, SPEC, "-b", "eprove", "--plot", "{d}"], "--plot"),
    (["verify", SAFE, SPEC, "--cex-dir", "{f}"], "--cex-dir"),
    (["run-instance", VNN / "onnx/test_nano.onnx", VNN / "vnnlib/test_nano.vnnlib", "{d}"], "RESULT_FILE"),
    (["run-instance", VNN / "onnx/test_nano.onnx", VNN / "vnnlib/test_nano.vnnlib", "{d}/r.txt", "--json", "{d}"],
     "--json"),
    (["run-instances", VNN / "instances.csv", "--out", "{d}"], "--out"),
    (["regress", DATA / "regress" / "none.toml", "--junit", "{d}"], "--junit"),
    (["regress", DATA / "regress" / "none.toml", "--json", "{d}"], "--json"),
    (["plot", "{d}/none.json", "--out", "{d}"], "--out"),
    (["envs", "show", "playground", "--out", "{d}"], "--out"),
    (["train", "bc", "playground", "--out", "{f}"], "--out"),
    (["train", "check", SAFE, "--spec", SPEC, "--json", "{d}"], "--json"),
    (["certificate", "check", "{d}/c.json", "--model", SAFE, "--spec", SPEC, "--timeout", "inf"], "--timeout"),
])
def test_bad_output_path_is_a_usage_error(tmp_path, argv, option):
    f = tmp_path / "a_file"
    f.write_text("keep")
    args = [str(a).replace("{d}", str(tmp_path)).replace("{f}", str(f)) for a in argv]
    r = run(*args)
    usage_error(r, option)
    assert f.read_text() == "keep"


def test_spec_cli_output_paths(tmp_path):
    from fearl.cli.spec_cmd import app as spec_app

    f = tmp_path / "a_file"
    f.write_text("")
    usage_error(run("check", SPEC, "--json", tmp_path, application=spec_app), "--json")
    usage_error(run("export", SPEC, "--vnnlib", f, application=spec_app), "--vnnlib")
    usage_error(run("export", SPEC, "--vnnlib", tmp_path / "v", "--timeout", "inf", application=spec_app),
                "--timeout")
    usage_error(run("import", VNN / "vnnlib/test_nano.vnnlib", "-o", tmp_path, application=spec_app), "--output")


@pytest.mark.parametrize("argv, option", [
    (["verify", SAFE, SPEC, "--timeout", "inf"], "--timeout"),
    (["verify", SAFE, SPEC, "--seed", "-1"], "--seed"),
    (["run-instance", VNN / "onnx/test_nano.onnx", VNN / "vnnlib/test_nano.vnnlib", "{d}/r.txt", "--timeout", "inf"],
     "--timeout"),
    (["run-instance", VNN / "onnx/test_nano.onnx", VNN / "vnnlib/test_nano.vnnlib", "{d}/r.txt", "--seed", "-1"],
     "--seed"),
    (["run-instances", VNN / "instances.csv", "--out", "{d}/r.csv", "--timeout-scale", "0"], "--timeout-scale"),
])
def test_bad_option_values_are_usage_errors(tmp_path, argv, option):
    # these were backend errors (exit 5) before
    r = run(*[str(a).replace("{d}", str(tmp_path)) for a in argv])
    usage_error(r, option)
    assert not (tmp_path / "r.txt").exists() and not (tmp_path / "r.csv").exists()


# --- run-instance never leaves a stale result ---------------------------------------------
def test_run_instance_removes_an_old_result_before_work(tmp_path, monkeypatch):
    res = tmp_path / "res.txt"
    res.write_text("unsat\n")  # from an earlier run

    def killed(*a, **k):
        raise KeyboardInterrupt  # e.g. the competition's deadline signal

    import fearl.vnncomp

    monkeypatch.setattr(fearl.vnncomp, "solve_instance", killed)
    r = run("run-instance", VNN / "onnx/test_nano.onnx", VNN / "vnnlib/test_nano.vnnlib", res)
    assert r.exit_code == 130
    assert not res.exists()


def test_run_instance_crash_writes_error(tmp_path, monkeypatch):
    res = tmp_path / "res.txt"
    res.write_text("unsat\n")

    def bug(*a, **k):
        raise RuntimeError("boom")

    import fearl.vnncomp

    monkeypatch.setattr(fearl.vnncomp, "solve_instance", bug)
    run("run-instance", VNN / "onnx/test_nano.onnx", VNN / "vnnlib/test_nano.vnnlib", res)
    assert res.read_text() == "error\n"


# --- help, version, markup ---------------------------------------------------------------
def test_version_and_short_help():
    from fearl import __version__

    r = run("--version")
    assert r.exit_code == 0 and r.stdout.strip() == f"fearl {__version__}"
    for argv in (["-h"], ["verify", "-h"], ["certificate", "check", "-h"], ["envs", "show", "-h"], ["run-instances", "-h"]):
        r = run(*argv)
        assert r.exit_code == 0 and "Usage" in r.stdout, (argv, r.output)
    from fearl.cli.spec_cmd import app as spec_app

    r = run("--version", application=spec_app)
    assert r.exit_code == 0 and r.stdout.strip() == f"fearl-spec {__version__}"
    for argv in (["-h"], ["fmt", "-h"], ["export", "-h"]):
        r = run(*argv, application=spec_app)
        assert r.exit_code == 0 and "Usage" in r.stdout, (argv, r.output)


def _plain(text: str) -> str:
    return re.sub(r"\x1b\[[0-9;]*m", "", text)


def test_rich_markup_in_help_is_shown_literally():
    r = run("verify", "--help")
    assert r.exit_code == 0
    assert "[exact]" in _plain(r.stdout)  # "--config ... one table per backend ([exact], [z3]...)"


# --- fearl-spec fmt --check over many files ----------------------------------------------
def test_fmt_check_many_files(tmp_path):
    from fearl.cli.spec_cmd import app as spec_app

    good = sorted((ROOT / "specs").glob("*.spec"))
    r = run("fmt", "--check", *good, application=spec_app)
    assert r.exit_code == 0, r.output
    messy1, messy2 = tmp_path / "m1.spec", tmp_path / "m2.spec"
    for m in (messy1, messy2):
        m.write_text("(sensor s 0 1.0) (actions (A 0)(B 1))\n(property p (when (<= s .5)) (forbid A))")
    r = run("fmt", "--check", good[0], messy1, messy2, application=spec_app)
    assert r.exit_code == 1 and "m1.spec" in r.stderr and "m2.spec" in r.stderr and "2 of 3" in r.stderr
    r = run("fmt", "--check", messy1, ROOT / "tests/spec/data/broken_syntax.spec", application=spec_app)
    assert r.exit_code == 2 and "bad number" in r.stderr and "m1.spec" in r.stderr
    assert run("fmt", "--in-place", messy1, messy2, application=spec_app).exit_code == 0
    assert run("fmt", "--check", messy1, messy2, application=spec_app).exit_code == 0
    r = run("fmt", messy1, messy2, application=spec_app)
    assert r.exit_code == 2 and "--check or --in-place" in r.stderr


# --- counterexample files only where asked -----------------------------------------------
def test_no_counterexample_files_unless_asked(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = run("verify", UNSAFE, SPEC, "-q", "--json", tmp_path / "out" / "r.json")
    assert r.exit_code == 1, r.output
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["out", "r.json"]
    r = run("verify", UNSAFE, SPEC, "-q", "--cex-dir", tmp_path / "cex")
    assert r.exit_code == 1 and (tmp_path / "cex" / "p_right.json").is_file()
    assert not (ROOT / "counterexamples").exists()  # the stray folder is gone from the repository


# --- one TOML loader ---------------------------------------------------------------------
def test_one_toml_loader():
    users = [p.relative_to(ROOT).as_posix() for p in (ROOT / "fearl").rglob("*.py") if "tomllib" in p.read_text()]
    assert users == ["fearl/config.py"]


@pytest.mark.parametrize("argv", [
    ["verify", SAFE, SPEC, "--config", "{bad}"],
    ["regress", "{bad}"],
    ["train", "bc", "playground", "--out", "{d}/o", "--config", "{bad}"],
])
def test_bad_toml_is_a_located_error_everywhere(tmp_path, argv):
    bad = tmp_path / "bad.toml"
    bad.write_text('[exact]\nsplit = "widest\n')
    r = run(*[str(a).replace("{bad}", str(bad)).replace("{d}", str(tmp_path)) for a in argv])
    usage_error(r, f"{bad}:2:", "TOML syntax error")


def test_file_names_are_printed_as_written(tmp_path):
    pytest.importorskip("gymnasium")
    out = tmp_path / "[bold]ep.png"
    r = run("envs", "show", "playground", "--out", out, "--steps", "2")
    assert r.exit_code == 0, r.output
    assert out.is_file() and "[bold]ep.png" in _plain(r.stdout)


def test_regression_an_output_under_a_dangling_link_is_a_usage_error(tmp_path):
    """A dangling symbolic link among the output's folders passed the pre-check; the write failed after
    the work with a traceback and exit 1, which reads as "violated" (eleventh pass)."""
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    with pytest.raises(UsageError, match="symbolic link to nothing"):
        check_output_path(tmp_path / "dangling" / "c.json", "--out")
    r = run("verify", SAFE, SPEC, "--backend", "enumerate", "--out", tmp_path / "dangling" / "c.json")
    usage_error(r, "--out")


def test_an_output_folder_that_refuses_files_is_a_usage_error(tmp_path):
    # root passes os.access everywhere: the check creates (and removes) a file to be sure
    import os

    if os.path.isdir("/proc") and os.access("/proc", os.W_OK):
        with pytest.raises(UsageError, match="cannot write"):
            check_output_path("/proc/fearl-nope.json", "--json")
    assert not list(tmp_path.iterdir())
    check_output_path(tmp_path / "ok.json", "--json")
    assert not list(tmp_path.iterdir())  # the probe leaves nothing behind


def test_regression_an_output_folder_named_like_an_output_file_is_a_usage_error(tmp_path):
    # `--json X --cex-dir X` (X new) ran, wrote X as the result file and only then failed on X/<p>.json
    same = tmp_path / "same"
    with pytest.raises(UsageError, match="--cex-dir .*the same path as --json"):
        check_usage(outputs=[("--json", same)], dirs=[("--cex-dir", same)])
    r = run("verify", UNSAFE, SPEC, "--json", same, "--cex-dir", same, "-q")
    usage_error(r, "--cex-dir", "the same path as --json")
    assert not same.exists()
