import json

import numpy as np
import trimesh

from nets.engine import dataset
from nets.evaluation.metrics import score_files


def test_splits_are_by_subject(shared):
    s = dataset.splits()
    subjects = {k: {c.split("_")[0] for c in s[k]} for k in ("train", "val", "test")}
    assert not subjects["train"] & subjects["val"] and not subjects["train"] & subjects["test"]
    assert not subjects["val"] & subjects["test"]
    assert len(s["train"]) + len(s["val"]) + len(s["test"]) == 172
    assert set(dataset.TEST_CLIPS) <= set(s["test"])


def test_test_case_layout_and_perfect_score(shared, mid_body, tmp_path):
    rng = np.random.default_rng(0)
    dataset.build_test_case(tmp_path / "case", "07_01", mid_body, mid_body, 5, rng)
    scans = sorted((tmp_path / "case" / "source").glob("*.ply"))
    assert [p.name for p in scans] == [f"{i:04d}.ply" for i in range(5)]
    pc = trimesh.load(scans[0], process=False)
    assert len(pc.vertices) == 2048
    tgt = trimesh.load(tmp_path / "case" / "target.ply", process=False)
    assert np.allclose(tgt.vertices, mid_body.vertices, atol=1e-6)   # vertex order kept
    gt = np.load(tmp_path / "case" / "gt.npz")
    assert gt["vertices"].shape == (5, len(mid_body.vertices), 3) and gt["rotations"].shape == (5, 22, 4)
    assert json.loads((tmp_path / "case" / "case.json").read_text())["frames"] == 5
    s = score_files(tmp_path / "case" / "gt.npz", tmp_path / "case" / "gt.npz")
    assert s["MPJPE"] == 0 and s["MDEL"] == 0


def test_fast_case_plays_the_clip_faster(shared, mid_body, tmp_path):
    """A case at speed 2 shows in frame i the pose the clip has at frame 2 i of the same case at speed 1
    (the clip resampled at 15 frames a second and shown at 30), and says so in case.json."""
    for speed in (1.0, 2.0):
        dataset.build_test_case(tmp_path / f"s{speed:g}", "07_01", mid_body, mid_body, 8, np.random.default_rng(0),
                                speed=speed)
    slow, fast = (np.load(tmp_path / f"s{s}" / "gt.npz") for s in ("1", "2"))
    assert np.allclose(fast["rotations"][:4], slow["rotations"][::2], atol=1e-5)
    assert float(fast["fps"]) == 30.0
    assert json.loads((tmp_path / "s2" / "case.json").read_text())["speed"] == 2.0


def test_case_offset_starts_later_in_the_clip(shared, mid_body, tmp_path):
    """offset=3 shows in frame i the pose of frame i + 3 of the case without it, says so in case.json, and an
    offset past the clip's end is refused."""
    import pytest
    for off in (0, 3):
        dataset.build_test_case(tmp_path / f"o{off}", "07_01", mid_body, mid_body, 6, np.random.default_rng(0),
                                offset=off)
    early, late = (np.load(tmp_path / f"o{o}" / "gt.npz") for o in (0, 3))
    assert np.allclose(late["rotations"][:3], early["rotations"][3:], atol=1e-6)
    assert np.allclose(late["root"][:3], early["root"][3:], atol=1e-6)
    assert not np.allclose(late["rotations"][:3], early["rotations"][:3], atol=1e-3)
    assert json.loads((tmp_path / "o3" / "case.json").read_text())["offset"] == 3
    assert "offset" not in json.loads((tmp_path / "o0" / "case.json").read_text())
    with pytest.raises(ValueError, match="none left after offset"):
        dataset.build_test_case(tmp_path / "past", "07_01", mid_body, mid_body, 6, np.random.default_rng(0),
                                offset=100000)


def test_variety_table_has_a_row_per_case_and_the_columns_it_names(tmp_path):
    """per_case: one row per case in the cases' order, ten columns as its header says, ours beside the two
    baselines; and an evaluation of another case folder needs --out (docs/eval_compact.md is the test set's)."""
    import pytest
    from nets.evaluation.evaluate import BUDGET, ROWS, main
    from nets.evaluation.variety import per_case
    rows = lambda x: {ROWS[0]: {"MPJPE": 0.3, "Acc": 0.01}, ROWS[1]: {"MPJPE": 0.05, "Acc": 0.02},
                      ROWS[2]: {"MPJPE": x, "Acc": 0.005}}
    budget = {BUDGET[2]: 0.02, BUDGET[10]: 0.01}
    results = {"b": {"rows": rows(0.04), "budget": budget}, "a": {"rows": rows(0.2), "budget": budget}}
    cases = [{"name": "a", "motion": "jump"}, {"name": "b", "motion": "dance"}]
    lines = per_case(results, cases).strip().splitlines()
    assert len(lines) == 4 and all(l.count("|") == 11 for l in lines)
    assert lines[2].startswith("| a | jump | 0.2000 | 0.0500 | 0.3000 | 0.0050 | 0.0200 | 0.0100 | 0.0200 |")
    assert lines[3].startswith("| b | dance | 0.0400 |")
    (tmp_path / "cases.json").write_text("[]")
    with pytest.raises(SystemExit, match="needs --out"):
        main(["--testset", str(tmp_path)])


def test_negative_offset_is_refused(shared, mid_body, tmp_path):
    import pytest
    with pytest.raises(ValueError, match="offset must be >= 0"):
        dataset.build_test_case(tmp_path / "neg", "07_01", mid_body, mid_body, 4, np.random.default_rng(0), offset=-3)


def test_variety_cases_use_training_clips_only(shared):
    """The variety probe's motions come from the training split alone (its figures choose nothing and must not
    spend a validation or test clip), each once."""
    from nets.evaluation.variety import CLIPS
    train = set(dataset.splits()["train"])
    clips = [c for c, _, _ in CLIPS]
    assert set(clips) <= train and len(set(clips)) == len(clips)


def test_crouched_case_bends_the_knees_and_keeps_the_feet_on_the_floor(shared, mid_body, tmp_path):
    """bend=30: the knee's angle between thigh and shin grows by 30 degrees in every frame, the thigh leans
    forward (towards the body's front, -Y in T-pose, turned with the pelvis) by about half that, the soles
    stay level (the foot's bone keeps its angle to the floor), and the body's lowest point stays near where
    the upright clip had it (the next test: within a centimetre on a longer clip); case.json says so."""
    from nets.core.skeleton import JOINT_NAMES
    ix = {n: JOINT_NAMES.index(n) for n in ("pelvis", "left_hip", "right_hip", "left_knee", "left_ankle", "left_foot")}
    for bend in (0.0, 30.0):
        dataset.build_test_case(tmp_path / f"b{bend:g}", "07_01", mid_body, mid_body, 6, np.random.default_rng(0),
                                bend=bend)
    up, bent = (np.load(tmp_path / f"b{b}" / "gt.npz") for b in ("0", "30"))

    def angle(u, v):
        u, v = u / np.linalg.norm(u, axis=-1, keepdims=True), v / np.linalg.norm(v, axis=-1, keepdims=True)
        return np.degrees(np.arccos(np.clip((u * v).sum(-1), -1, 1)))
    knee = {}
    for name, g in (("up", up), ("bent", bent)):
        J = g["joints"]
        thigh, shin = J[:, ix["left_knee"]] - J[:, ix["left_hip"]], J[:, ix["left_ankle"]] - J[:, ix["left_knee"]]
        foot = J[:, ix["left_foot"]] - J[:, ix["left_ankle"]]
        front = np.cross(J[:, ix["left_hip"]] - J[:, ix["right_hip"]], [0.0, 0.0, 1.0])   # -Y in T-pose
        front /= np.linalg.norm(front, axis=-1, keepdims=True)
        lean = np.degrees(np.arctan2((thigh * front).sum(-1), -thigh[:, 2]))      # the thigh forward of down
        knee[name] = (angle(thigh, shin), np.degrees(np.arcsin(foot[:, 2] / np.linalg.norm(foot, axis=-1))), lean)
    assert np.allclose(knee["bent"][0] - knee["up"][0], 30, atol=2)      # a hinge: the bend adds up in plane
    assert np.allclose(knee["bent"][1], knee["up"][1], atol=3)           # the sole's slope kept
    assert np.allclose(knee["bent"][2] - knee["up"][2], 15, atol=4)      # the thigh forward by half the bend
    low = lambda g: g["vertices"][..., 2].min(1)
    assert np.abs(low(bent) - low(up)).mean() < 0.02     # the lowering smoothed (over all 6 frames here)
    assert (bent["root"][:, 2] < up["root"][:, 2] - 0.02).all()          # the pelvis lower
    assert json.loads((tmp_path / "b30" / "case.json").read_text())["bend"] == 30.0
    assert "bend" not in json.loads((tmp_path / "b0" / "case.json").read_text())
    assert json.loads((tmp_path / "b30" / "case.json").read_text())["bend_smooth"] == dataset.BEND_SMOOTH


def test_bent_legs_lowers_the_pelvis_smoothly(shared, mid_body):
    """Frame by frame (smooth=0) the lowering keeps the body's lowest point exactly where the clip had it, but
    the pelvis then jolts (its vertical acceleration twice the upright clip's: the lowest vertex moves from
    foot to foot at other frames in the bent pose); smoothed (the default), the pelvis moves about as smoothly
    as in the upright clip, its lowest point on average within a centimetre of the clip's. A training clip."""
    from nets.engine.dataset import bent_legs, motion, pose_sequence, retarget_root
    m = motion("02_01", fps=30.0)
    start = int(np.argmax(np.abs(m["root"]).sum(1) > 0))
    rots, root = m["rotations"][start:start + 60], m["root"][start:start + 60]
    pose = lambda q, r: pose_sequence(mid_body, q, retarget_root(r, mid_body))
    low = lambda p: p.vertices[..., 2].min(1)
    jolt = lambda p: float(np.abs(np.diff(p.root[:, 2], 2)).mean())
    up = pose(rots, root)
    exact, smooth = (pose(*bent_legs(rots, root, mid_body, 35.0, **kw)) for kw in ({"smooth": 0}, {}))
    assert np.allclose(low(exact), low(up), atol=1e-4)
    assert jolt(exact) > 2 * jolt(up)
    assert jolt(smooth) < 1.3 * jolt(up)
    assert np.abs(low(smooth) - low(up)).mean() < 0.01


def test_valset_rebuilds_crouched_cases_of_another_smoothing(tmp_path):
    """A cached crouched case whose case.json lacks the current bend smoothing is rebuilt, not reused; an
    upright case never is."""
    from nets.evaluation.tune import _stale
    case = tmp_path / "c"
    case.mkdir()
    (case / "case.json").write_text(json.dumps({"bend": 35.0}))
    assert _stale(case, {"bend": 35.0})
    assert not _stale(case, {"speed": 2.0})
    (case / "case.json").write_text(json.dumps({"bend": 35.0, "bend_smooth": dataset.BEND_SMOOTH}))
    assert not _stale(case, {"bend": 35.0})
