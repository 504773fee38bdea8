"""The from-scratch recipe (nets.training.recipe): its chain, its scaling, resuming, and the folder it assembles."""
import json
import subprocess
import sys

import pytest

from nets.training import recipe

REAL_CALL = subprocess.call


def _stages(work, dest, scale=1.0):
    return [s for phase in recipe.phases(work, dest, scale) for lane in phase for s in lane]


def _arg(argv, flag):
    return argv[argv.index(flag) + 1]


def test_chain_reads_what_the_stages_before_it_wrote(tmp_path):
    dest = tmp_path / "w"
    stages = dict(_stages(tmp_path, dest))
    # phase 1: SKR beside SKIN then SMRM; then the refiners in the runtime's order; then the fine-tune
    names = [n for n, _ in _stages(tmp_path, dest)]
    assert names.index("skin") < names.index("smrm") < names.index("assemble")
    assert names.index("assemble") < names.index("rest_refiner") < names.index("source_refiner") \
        < names.index("point_refiner") < names.index("point_refiner_2") < names.index("windows_90")
    assert names[-3:] == ["windows_merge", "smrm_ft", "finish"]
    for name in ("rest_refiner", "source_refiner", "point_refiner", "point_refiner_2"):
        assert _arg(stages[name], "--weights") == str(dest) and "--write" in stages[name]
    assert _arg(stages["point_refiner_2"], "--stage") == "2"
    merged = stages["windows_merge"]
    for seed in ("90", "100"):
        assert _arg(stages[f"windows_{seed}"], "--out") in merged
        assert _arg(stages[f"windows_{seed}"], "--runtime") == str(dest)
    ft = stages["smrm_ft"]
    assert _arg(ft, "--skr-windows") == _arg(merged, "--out")
    assert _arg(ft, "--init") == str(tmp_path / "runs" / "smrm_first.safetensors")
    # nothing writes into the repository's docs or the shared caches: every stage that could names its files
    needs = {"rest_refiner": ("--out",), "source_refiner": ("--out", "--data"), "point_refiner": ("--out", "--data"),
             "point_refiner_2": ("--out", "--data"), "windows_90": ("--out",), "windows_100": ("--out",),
             "windows_merge": ("--out",), "skr": ("--out",), "skin": ("--out",), "smrm": ("--out",),
             "smrm_ft": ("--out",)}
    for name, flags in needs.items():
        for flag in flags:
            assert _arg(stages[name], flag).startswith(str(tmp_path)), (name, flag)


class _Parsed(Exception):
    pass


def test_every_stage_parses_with_its_own_command_line(tmp_path, monkeypatch):
    """Each stage's arguments go through the argument parser of the command it runs (stopped right after
    parsing): a flag the command does not take, or a bad value, fails here."""
    import argparse
    import importlib
    parse = argparse.ArgumentParser.parse_args

    def parsed(self, args=None, namespace=None):
        ns = parse(self, args, namespace)
        raise _Parsed(ns)
    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", parsed)
    for name, argv in _stages(tmp_path, tmp_path / "w"):
        with pytest.raises(_Parsed) as e:
            importlib.import_module(argv[0]).main(argv[1:])
        if "--out" in argv:
            assert str(vars(e.value.args[0])["out"]) == _arg(argv, "--out"), name


def test_scale_shrinks_every_budget(tmp_path):
    full, small = dict(_stages(tmp_path, tmp_path / "w")), dict(_stages(tmp_path, tmp_path / "w", 0.1))
    for name, flag in (("skr", "--minutes"), ("smrm", "--minutes"), ("smrm_ft", "--minutes"),
                       ("source_refiner", "--sequences"), ("point_refiner", "--steps"), ("windows_90", "--windows")):
        assert float(_arg(small[name], flag)) < float(_arg(full[name], flag))
    assert float(_arg(full["skr"], "--minutes")) == 58.0


def test_refuses_the_shipped_folder_and_bad_scales(tmp_path, monkeypatch, capsys):
    def never(*a, **k):
        raise AssertionError("the recipe went on to run its stages")
    monkeypatch.setattr(recipe, "phases", never)
    monkeypatch.setattr(recipe.subprocess, "call", never)
    for args, why in (([ "--dest", str(recipe.WEIGHTS_DIR / "compact")], "shipped folder"),
                      (["--scale", "0"], "--scale must be above 0")):
        with pytest.raises(SystemExit) as e:
            recipe.main(["--work", str(tmp_path), *args])
        assert e.value.code == 2 and why in capsys.readouterr().err


def test_assemble_takes_the_best_weights_and_drops_stale_refiners(tmp_path):
    runs, dest = tmp_path / "runs", tmp_path / "w"
    for name in recipe.NETS:
        (runs / name).mkdir(parents=True)
        (runs / name / f"{name}.safetensors").write_text(f"{name} last")
    (runs / "skr" / "skr_best.safetensors").write_text("skr best")
    dest.mkdir()
    (dest / "rest_refiner.npz").write_text("fitted for other weights")
    (dest / "point_refiner.npz").write_text("fitted for other weights")
    recipe.assemble(tmp_path, dest, final=False)
    assert (dest / "skr.safetensors").read_text() == "skr best"
    assert (dest / "skin.safetensors").read_text() == "skin last"
    assert (runs / "smrm_first.safetensors").read_text() == "smrm last"
    assert not (dest / "point_refiner.npz").exists() and not (dest / "rest_refiner.npz").exists()
    assert json.loads((dest / "runtime.json").read_text()) == \
        json.loads((recipe.WEIGHTS_DIR / "compact" / "runtime.json").read_text())
    (runs / "smrm_ft").mkdir()
    (runs / "smrm_ft" / "smrm_best.safetensors").write_text("fine-tuned")
    recipe.assemble(tmp_path, dest, final=True)
    assert (dest / "smrm.safetensors").read_text() == "fine-tuned"
    assert (dest / "skr.safetensors").read_text() == "skr best"


def _fake(tmp_path, monkeypatch, fail=None):
    """Stages replaced by commands that append their name to a file (``fail``: that one exits 3)."""
    order = tmp_path / "order.txt"

    def phases(work, dest, scale):
        def st(n):
            code = f"open({str(order)!r}, 'a').write({n!r} + '\\n')" + ("; raise SystemExit(3)" if n == fail else "")
            return (n, ["-c", code])
        return [[[st("a")], [st("b"), st("c")]], [[st("d"), st("e")]]]
    monkeypatch.setattr(recipe, "phases", phases)
    real = REAL_CALL

    def call(cmd, **k):         # python -m -c CODE -> python -c CODE, its output still to the stage's log
        assert cmd[1:3] == ["-m", "-c"]
        return real([sys.executable, *cmd[2:]], **k)
    monkeypatch.setattr(recipe.subprocess, "call", call)
    return order


def test_resume_skips_what_finished_and_reruns_what_follows_a_rerun(tmp_path, monkeypatch):
    order = _fake(tmp_path, monkeypatch, fail="d")
    with pytest.raises(SystemExit, match="d failed"):
        recipe.main(["--work", str(tmp_path)])
    assert sorted(order.read_text().split()) == ["a", "b", "c", "d"]      # e never started
    rec = json.loads((tmp_path / "recipe.json").read_text())["stages"]
    assert rec["d"]["rc"] == 3 and rec["a"]["rc"] == 0
    order.unlink()
    _fake(tmp_path, monkeypatch)
    recipe.main(["--work", str(tmp_path)])
    assert order.read_text().split() == ["d", "e"]                       # a, b, c kept
    assert "| e |" in (tmp_path / "recipe.md").read_text()
    # c run again: what follows it (phase 2) runs again too, a and b do not
    rec = json.loads((tmp_path / "recipe.json").read_text())
    del rec["stages"]["c"]
    (tmp_path / "recipe.json").write_text(json.dumps(rec))
    order.unlink()
    recipe.main(["--work", str(tmp_path)])
    assert order.read_text().split() == ["c", "d", "e"]
    assert (tmp_path / "logs" / "e.log").exists()
    # a call that dies after a stage started has forgotten what follows it: the next call runs it all again
    rec = json.loads((tmp_path / "recipe.json").read_text())
    del rec["stages"]["c"]
    (tmp_path / "recipe.json").write_text(json.dumps(rec))
    order.unlink()
    _fake(tmp_path, monkeypatch, fail="d")
    with pytest.raises(SystemExit):
        recipe.main(["--work", str(tmp_path)])
    assert set(json.loads((tmp_path / "recipe.json").read_text())["stages"]) == {"a", "b", "c", "d"}
    order.unlink()
    _fake(tmp_path, monkeypatch)
    recipe.main(["--work", str(tmp_path)])
    assert order.read_text().split() == ["d", "e"]


def test_a_changed_command_runs_again(tmp_path, monkeypatch):
    order = _fake(tmp_path, monkeypatch)
    recipe.main(["--work", str(tmp_path)])
    rec = json.loads((tmp_path / "recipe.json").read_text())
    rec["stages"]["b"]["command"] += " --minutes 1"          # as if run with another budget
    (tmp_path / "recipe.json").write_text(json.dumps(rec))
    order.unlink()
    recipe.main(["--work", str(tmp_path)])
    assert order.read_text().split() == ["b", "c", "d", "e"]
