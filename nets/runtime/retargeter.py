"""Online retargeting in numpy: the one inference implementation (headless command and Blender alike).

:class:`Retargeter` predicts the target's rest joints (SKR) and skinning
weights (SKIN) once, then :meth:`Retargeter.step` takes one scan per frame:
SKR on the scan (under several hypotheses until the first choice among them is made, then, with
``follow``, once a scan, turned to face as the frame before), the source joints smoothed over a fixed lag (``latency``
frames, :class:`nets.core.filters.LagSmoother`), corrected by the source refiner (from the joints,
:mod:`nets.runtime.source_refine`) and the point refiner (from the scan's points around each joint,
:mod:`nets.runtime.point_refine`) where the weights folder has them, one SMRM step carrying the GRU
state, SMRM's rotations smoothed over ``rotation_lag`` more frames (and with ``swing_after`` turned part of
the way to the source joints' bone directions), the root by SPEC 5's rule, FK, and LBS of the pruned weights. With L = latency + rotation_lag,
``step`` gives frame t once scan t + L is in, and :meth:`finish` the last L frames. :meth:`run` does a whole sequence in one call
(frames batched through SKR and FK) with the same result as stepping.

The root rule needs the source's pelvis height in T-pose, which a posed scan
sequence does not show. It is estimated as the target's pelvis height times
the ratio of leg lengths (thigh + shin, both sides), the source's taken as the
running percentile (:data:`HEIGHT_QUANTILE`, or ``runtime.json``'s ``height_quantile``: it depends on how
short a given SKR reads bent legs) over the frames seen so far (up to :data:`HEIGHT_FRAMES`),
robust to SKR's per-frame errors and to its shortening of bent legs (chosen on
the validation cases, where the median read low), then frozen. With ``runtime.json``'s ``contact_scale`` (a
percentile; 50 in the shipped settings) the root's scale is the geometric mean of that rule's and a second
one from floor contact: the target's pelvis height above its own lowest point, posed by SMRM's rotations
(turned as ``swing_after`` turns them), over the source's smoothed pelvis height above its scan's lowest point (a running percentile over the same
frames; bent legs bend both bodies alike). The target's T-pose reading goes through ``rest_refiner.npz``
(:mod:`nets.runtime.rest_refine`) when the weights folder has one. With ``runtime.json``'s ``pelvis_height``
set (a percentile), that estimate is averaged with a second one that does not depend on the body's
proportions: the running percentile of the pelvis's own height above the scan's lowest point (the standing
foot; an upright walk's highest pelvis is near its standing height). 90 read the validation walks best
(``python -m nets.evaluation.root_scale``), but a crouched walk never shows the standing pelvis, so it is off
in the shipped settings (README, *Results*). ``runtime.json``'s ``height_model`` replaces the leg ratio by a
ridge regression of the log pelvis height on the logs of the source's bone lengths (running percentiles over
the same frames), fitted on fresh sequences the runtime read (``python -m nets.training.height``); also off in
the shipped settings (README, *Results*). Its ``height_rule`` "bones" reads instead the source's own T-pose
column (the lower ankle's height above the scan's lowest point, thigh + shin and the pelvis above the hips,
running percentiles over the same frames, times ``height_bias``, which ``nets.training.height`` fits); off too.
"""
from __future__ import annotations

import functools
import json
import os
import threading
from concurrent.futures import ThreadPoolExecutor, wait
from pathlib import Path

import numpy as np

from ..core.blas import one_blas_thread, single_threaded
from ..core.canonical import mirrored_frame
from ..core.filters import ALPHA, BETA, MIN_WIDTH, LagSmoother, RootFilter
from ..core.ik import correct_swing, heading
from ..core.inputs import InputError, check_points, check_target, subsample, target_samples
from ..core import quat
from ..core.kinematics import SkinningBasis, forward_kinematics
from ..core.skeleton import BONE_GROUPS, MIRROR, bone_group_lengths
from . import networks
from .head import HeadTwist, head_axis
from .point_refine import FIRST, POINT_SEED, SECOND, PointRefiner
from .rest_refine import RestRefiner
from .source_refine import SourceRefiner
from .weights import load

WEIGHTS_DIR = Path(__file__).resolve().parent.parent / "weights"
HEIGHT_FRAMES = 90
HEIGHT_QUANTILE = 90    # SKR reads bent legs a little short; chosen on the validation cases over the median
                        # (runtime.json's height_quantile overrides it)
TARGET_SAMPLES = 4      # SKR on the target: this many point samples, each also mirrored, averaged (runtime.json's
                        # target_samples and target_points override it and SKR's own point count: chosen on the
                        # validation targets, `python -m nets.evaluation.skr_check --targets`)
HYPOTHESES = 4          # SKR on a scan: the cloud, its mirror image, each read both ways round (see below)
CLOSE = 0.02            # hypotheses within this of the best one (mean joint distance, m) are averaged
ANKLE_QUANTILE = 10     # height_rule "bones": the percentile of the lower ankle's height above the scan's lowest
                        # point that is read as the ankle's height in T-pose (a flat standing foot)
CONTACT_ABOVE = 0.5     # the contact scale reads frames whose source pelvis is at least this share of its height up
CONTACT_RANGE = 1.25    # and turns the leg ratio's scale by at most this factor either way
CONTACT_WEIGHT = 0.5    # the contact ratio's weight in the geometric mean of the two scales (runtime.json's contact_weight)
CHUNK = 16              # frames per SKR batch and per skinning batch when a call has many frames
FOLLOW_BLOCK = 32       # frames read together after the first choice (their turns guessed, then checked)
BLEND_FLOATS = 1 << 23  # LBS blends at most this many floats of maps a call (32 MB): all of CHUNK frames up to
# 43,690 vertices, the bundled target's 13,718 among them
SKIN_VERTICES = 16384   # SKIN reads the target this many vertices at a time: its hidden layers over all of a 219,368-
# vertex target (a photogrammetry scan's size) held hundreds of MB at once (docs/memory.md, "A large target")
WORKERS = min(4, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)
_pool: ThreadPoolExecutor | None = None
_pool_lock = threading.Lock()


POOL_NAME = "scan-retarget"
_local = threading.local()


def _inside_map() -> bool:
    return getattr(_local, "inside", False)


def _map(fn, items: list) -> list:
    """fn over items, in WORKERS threads when there are several: numpy releases the GIL in its array loops and
    BLAS calls, so batches of frames go through SKR (or skinning) on all cores at once (docs/benchmark.md).
    Called from inside such a call (a pool waiting on itself would deadlock), it runs serially, and so does
    :meth:`Retargeter._skr`: an item's result does not depend on which thread took it. If an item raises,
    the others are left undone, every thread is waited for, and the first error is raised."""
    global _pool
    if len(items) < 2 or not _threads_ok():
        return [fn(i) for i in items]
    with _pool_lock:
        if _pool is None:
            _pool = ThreadPoolExecutor(WORKERS - 1, thread_name_prefix=POOL_NAME)
    # the caller's thread works too: every thread takes the next item until none is left
    out, todo, lock, failed = [None] * len(items), iter(range(len(items))), threading.Lock(), []

    def work():
        _local.inside = True
        try:
            while not failed:
                with lock:
                    i = next(todo, None)
                if i is None:
                    return
                try:
                    out[i] = fn(items[i])
                except BaseException as e:
                    failed.append(e)
        finally:
            _local.inside = False
    helpers = [_pool.submit(work) for _ in range(min(WORKERS, len(items)) - 1)]
    work()
    for h in helpers:          # a helper still queued (the pool busy with another caller's items) is not needed
        h.cancel()
    wait(helpers)
    if failed:
        raise failed[0]
    return out


def _one_blas(method):
    """The method with BLAS at one thread (:func:`nets.core.blas.one_blas_thread`: inside Blender numpy's
    OpenBLAS runs one thread per core, which the runtime's own threads would oversubscribe)."""
    @functools.wraps(method)
    def wrapped(*a, **k):
        with one_blas_thread():
            return method(*a, **k)
    return wrapped


def _threads_ok() -> bool:
    """The runtime's own threads are used only while BLAS runs one thread (or BLAS cannot be told)."""
    return WORKERS > 1 and not _inside_map() and single_threaded()


def _split(n: int, parts: int) -> list:
    """0..n in up to ``parts`` contiguous slices of near-equal length (none empty)."""
    edges = np.linspace(0, n, min(parts, n) + 1).round().astype(int)
    return [slice(a, b) for a, b in zip(edges[:-1], edges[1:])]


def _mirror(P):
    """Clouds (B, N, 3) mirrored x -> -x about their centroids c (B, 1, 3): (mirror images, c)."""
    c = P.mean(1, keepdims=True)
    Pm = P.copy()
    Pm[..., 0] = 2 * c[..., 0] - Pm[..., 0]
    return Pm, c


def _mirror_back(J, c):
    """SKR's readings (..., B, 22, 3) of mirror images (:func:`_mirror`) -> the skeletons of the clouds
    themselves: mirrored back about c, left and right swapped."""
    J = J[..., MIRROR, :]
    J[..., 0] = 2 * c[..., 0] - J[..., 0]
    return J


PER_FRAME_SHAPES = {"joints": (22, 3), "rotations": (22, 4), "root": (3,), "source_joints": (22, 3)}


def height_features(bones: np.ndarray, quantiles) -> np.ndarray:
    """Bone-group lengths (..., T, 13) of T frames (:func:`nets.core.skeleton.bone_group_lengths`) -> the
    features of ``runtime.json``'s ``height_model`` (..., 13 * len(quantiles)): the logs of their
    percentiles over the frames."""
    b = np.asarray(bones, np.float64)
    return np.log(np.maximum(np.concatenate([np.percentile(b, q, axis=-2) for q in quantiles], -1), 1e-6))


def target_clouds(V, faces, n_points: int, samples: int) -> list:
    """The point samples SKR reads a T-pose target from (:func:`nets.core.inputs.target_samples`, seeds 0 ..)."""
    return target_samples(V, faces, n_points, range(samples))


def skeleton_of(skr, clouds: list) -> np.ndarray:
    """SKR's reading of a T-pose: the mean over the clouds and their mirror images (mirrored back)."""
    mirrored = [c * np.array([-1, 1, 1], np.float32) for c in clouds]
    J = skr(np.stack(clouds + mirrored))
    k = len(clouds)
    Jm = J[k:][:, MIRROR] * np.array([-1, 1, 1], np.float32)    # mirror back, left <-> right
    return np.concatenate([J[:k], Jm]).mean(0).astype(np.float32)


def _root_at(rows, S):
    """Roots (..., 3) from :meth:`Retargeter._placed`'s rows (..., 5) [P, D, S'] at the scales S (...): S P - (0, 0, D)."""
    root = S[..., None] * rows[..., :3]
    root[..., 2] -= rows[..., 3]
    return root


def leg_length(j):
    """(..., 22, 3) -> mean of the left/right thigh + shin lengths (...)."""
    n = lambda a, b: np.linalg.norm(j[..., a, :] - j[..., b, :], axis=-1)
    return 0.5 * (n(1, 4) + n(4, 7) + n(2, 5) + n(5, 8))


def column_ends(j, floor):
    """height_rule "bones"'s two terms besides the legs, of source joints (..., 22, 3) over their scans' lowest
    points (...): the pelvis's height above the hips' midpoint and the lower ankle's height above the floor."""
    return j[..., 0, 2] - 0.5 * (j[..., 1, 2] + j[..., 2, 2]), np.minimum(j[..., 7, 2], j[..., 8, 2]) - floor


class Retargeter:
    """step(scan) -> per-frame outputs; run(scans); reset(); static_outputs() (SPEC 7 keys)."""

    @_one_blas
    def __init__(self, target_points, faces=None, weights_dir: Path | None = None, preset: str = "compact",
                 scan_points: int | None = None, hypotheses: int | None = None, latency: int | None = None,
                 rotation_lag: int | None = None, follow: int | None = None, root_lag: int | None = None,
                 floor_contact: float | None = None, source_refiner: bool = True,
                 point_refiner: bool = True, second_point_refiner: bool = True):
        if hypotheses is not None and hypotheses not in (1, 2, 4):
            raise ValueError(f"hypotheses must be 1, 2 or 4, got {hypotheses}")
        for name, v in (("latency", latency), ("rotation_lag", rotation_lag)):
            if v is not None and not (isinstance(v, (int, np.integer)) and 0 <= v <= 30):
                raise ValueError(f"{name} must be a whole number of frames from 0 to 30, got {v}")
        if scan_points is not None and not (isinstance(scan_points, (int, np.integer)) and 64 <= scan_points <= 8192):
            raise ValueError(f"scan_points must be a whole number from 64 to 8192, got {scan_points}")
        folder = Path(weights_dir) if weights_dir else WEIGHTS_DIR / preset
        # the online settings: as chosen on validation cases (runtime.json, nets.evaluation.tune), else as
        # SKR and SMRM were trained; arguments override them
        settings = json.loads((folder / "runtime.json").read_text()) if (folder / "runtime.json").exists() else {}
        P, cfg = load(folder, "skr")
        # SKR reads the target from target_points points (once, target_samples times; SKR's own count and
        # TARGET_SAMPLES by default); each scan from scan_points (every frame: the runtime's largest cost,
        # docs/benchmark.md)
        self.skr = networks.SKR(P, cfg)
        self.n_points = int(settings.get("target_points", cfg["points"]))
        self.target_samples = int(settings.get("target_samples", TARGET_SAMPLES))
        if not (64 <= self.n_points <= 16384 and 1 <= self.target_samples <= 32):
            raise ValueError(f"{folder / 'runtime.json'}: target_points must be 64 to 16384 and target_samples 1 to "
                             f"32, got {self.n_points} and {self.target_samples}")
        self.scan_points = int(scan_points or settings.get("scan_points", cfg["points"]))
        self.hypotheses = int(hypotheses or settings.get("hypotheses", HYPOTHESES))
        # after the first choice among the hypotheses, ``follow`` readings a scan (1: the scan; 2: it and its
        # mirror image), each turned so that it faces as the previous frame's skeleton did (see _follow); 0: all
        # hypotheses on every scan
        follow = int(settings.get("follow", 0) if follow is None else follow)
        if follow not in (0, 1, 2):
            raise ValueError(f"follow must be 0, 1 or 2 readings a scan, got {follow}")
        self.follow = follow if self.hypotheses > 1 else 0
        P, cfg = load(folder, "smrm")
        self.smrm = networks.SMRM(P, cfg)
        self.joint_filter = tuple(settings.get("joint_filter", cfg.get("joint_filter", (1.0, 0.0))))
        self.root_filter_args = tuple(settings.get("root_filter", (ALPHA, BETA)))
        self.close = float(settings.get("close", CLOSE))
        def ranged(key, default, top, what, bottom=0.0, null=True):
            """runtime.json's number ``key`` (else ``default``), checked to lie in bottom .. top; None (null)
            stays None where ``null`` allows it and is refused otherwise."""
            v = settings.get(key, default)
            if (v is None and not null) or (v is not None and not bottom <= float(v) <= top):
                raise ValueError(f"{folder / 'runtime.json'}: {key} must be {what}, got {v}")
            return None if v is None else float(v)
        self.height_quantile = ranged("height_quantile", HEIGHT_QUANTILE, 100, "a percentile from 0 to 100")
        # the second estimate of the source's pelvis height (None: the leg ratio alone)
        self.pelvis_height = ranged("pelvis_height", None, 100, "a percentile from 0 to 100 or null")
        # a model of the source's pelvis height from its bone lengths, in place of the leg ratio (None: the leg
        # ratio; nets.training.height fits it)
        self.height_model = self._height_model(settings.get("height_model"), folder)
        # what the source's pelvis height in T-pose is read from: "leg_ratio", the target's pelvis height times
        # the ratio of the leg lengths; "bones", the source's own T-pose column, bottom to top: its lower
        # ankle's height above the scan's lowest point (ANKLE_QUANTILE: a flat standing foot), its shin and
        # thigh (height_quantile of thigh + shin, as the leg ratio reads them) and its pelvis above its hips
        # (the median), times height_bias (what the runtime's joints read short or long, fitted on fresh
        # sequences by nets.training.height). SPEC 4's T-pose has the legs straight down, so on exact joints
        # this column is the pelvis height, whatever the body's proportions, where the leg ratio assumes the
        # target's
        self.height_rule = settings.get("height_rule", "leg_ratio")
        if self.height_rule not in ("leg_ratio", "bones"):
            raise ValueError(f"{folder / 'runtime.json'}: height_rule must be \"leg_ratio\" or \"bones\", "
                             f"got {self.height_rule!r}")
        if self.height_rule == "bones" and self.height_model is not None:
            raise ValueError(f"{folder / 'runtime.json'}: height_rule \"bones\" and height_model are two rules; "
                             f"set one")
        self.height_bias = ranged("height_bias", 1.0, 1.25, "a factor from 0.8 to 1.25", bottom=0.8, null=False)
        # which source joints the root rule reads (the leg lengths, height_model's bones, pelvis_height's pelvis):
        # "refined", the ones SMRM reads (after the source refiner and any joint filter), or "unrefined", the lag
        # smoother's (before both; the leg ratio's percentile was first chosen for those). nets.training.height
        # and nets.evaluation.root_scale read the refined ones (the shipped setting)
        self.height_joints = settings.get("height_joints", "refined")
        if self.height_joints not in ("refined", "unrefined"):
            raise ValueError(f"{folder / 'runtime.json'}: height_joints must be \"refined\" or \"unrefined\", "
                             f"got {self.height_joints!r}")
        # where the source refiner works: false, on the lag smoother's joints (the refiner is fitted on those);
        # true, on SKR's chosen readings before the smoother, which then also smooths the refiner's own
        # frame-to-frame jitter (then height_joints must be "refined"; nets.training.height's readings of such a
        # folder hand the refiner SKR's readings before the smoother, where it then works)
        self.refine_first = settings.get("refine_first", False)
        if not isinstance(self.refine_first, bool):
            raise ValueError(f"{folder / 'runtime.json'}: refine_first must be true or false, got {self.refine_first!r}")
        if self.refine_first and self.height_joints == "unrefined":     # there are no smoothed unrefined joints
            raise ValueError(f"{folder / 'runtime.json'}: height_joints \"unrefined\" needs refine_first false")
        # the fraction of the way SMRM's rotations are turned to the source's bone directions (nets.core.ik.
        # correct_swing: 1 puts the joints where the analytic rule does, keeping SMRM's twist and leaves)
        self.swing = ranged("swing", 0.0, 1, "a fraction from 0 to 1")
        # after the rotation smoother, each joint's local rotation turned this fraction of the way (a slerp) to
        # the one that puts the bones on the source joints (correct_swing with weight 1, keeping the twist and
        # the leaves), those joints smoothed over the rotation smoother's frames (a Gaussian of
        # swing_after_width frames, a weighted local linear fit over at most rotation_lag either side: no latency
        # of its own). The floor contact and the contact scale pose the target so turned. SMRM's temporal
        # context smooths its rotations, the analytic rule keeps SKR's jitter: a part of the way between
        # (chosen on the validation cases: README, *How it works*, step 3)
        self.swing_after = ranged("swing_after", 0.0, 1, "a fraction from 0 to 1", null=False)
        # the head's turn about the neck-to-head bone, read from the scan's points around the head (nets.runtime.
        # head): the weight of each frame's reading in the running angle from SMRM's facing to the scan's; null or
        # absent: SMRM's head as it is (chosen on the validation cases: README, *How it works*, step 3)
        twist = ranged("head_twist", None, 1, "a weight from 0 (exclusive) to 1 or null")
        try:
            self.head = HeadTwist(twist) if twist is not None else None
        except ValueError as e:         # 0: HeadTwist's own check, the file named
            raise ValueError(f"{folder / 'runtime.json'}: {e}") from None
        self.swing_after_width = ranged("swing_after_width", 1.5, 100, "a width in frames from 0.5 to 100",
                                        bottom=MIN_WIDTH, null=False)
        # frames of latency: SKR's source joints are smoothed over this many frames on either side
        # (nets.core.filters.LagSmoother); 0 is strictly causal
        self.latency = int(settings.get("latency", 0) if latency is None else latency)
        # the lag smoother's Gaussian width (frames; None: latency / 2 + 1 / 2, nets.core.filters.LagSmoother). A
        # number of frames, not a share of the latency: a --latency argument keeps runtime.json's width
        self.latency_width = ranged("latency_width", None, 100, "a width in frames from 0.5 to 100 or null",
                                    bottom=MIN_WIDTH)
        # and SMRM's rotations over this many more (a local linear fit, nets.core.filters.LagSmoother): frame t
        # is final once scan t + latency + rotation_lag is in
        self.rotation_lag = int(settings.get("rotation_lag", 0) if rotation_lag is None else rotation_lag)
        # that fit's Gaussian width (frames; None: rotation_lag / 2 + 1 / 2, nets.core.filters.LagSmoother), kept
        # as a number of frames as latency_width is (chosen on the validation cases: README, *How it works*, step 2)
        self.rotation_width = ranged("rotation_width", None, 100, "a width in frames from 0.5 to 100 or null",
                                     bottom=MIN_WIDTH)
        # that fit's degree: 1, a local linear fit (a quadratic trajectory's accelerations are cut); 2, a local
        # quadratic one (they pass, and so does more of SMRM's jitter)
        self.rotation_degree = settings.get("rotation_degree", 1)
        if type(self.rotation_degree) is not int or self.rotation_degree not in (1, 2):
            raise ValueError(f"{folder / 'runtime.json'}: rotation_degree must be 1 or 2, got {self.rotation_degree!r}")
        # and the root over this many of those frames (a local linear fit too, at LagSmoother's default width for
        # its lag: rotation_width is the rotations' alone; at most rotation_lag, so no
        # latency of its own: the root is held until its frame's rotations come out). Its scale, the running
        # estimate of the source's pelvis height, changes over the first frames, and the root with it; this
        # takes out the pelvis's remaining jitter and the steps of that scale (chosen on the validation cases: README, *Results*)
        root_lag = settings.get("root_lag", 0) if root_lag is None else root_lag
        if not (isinstance(root_lag, (int, np.integer)) and not isinstance(root_lag, bool) and 0 <= root_lag <= 30):
            raise ValueError(f"root_lag (argument or {folder / 'runtime.json'}) must be a whole number of frames "
                             f"from 0 to 30, got {root_lag!r}")
        self.root_lag = int(root_lag)
        # the root rule's scale (the leg ratio, turned by the contact scale: a running estimate) that each frame's root
        # takes: the estimate as it stood scale_ahead frames after the frame entered the root rule, and at most as it
        # stands when the output frame whose smoothing window holds it comes out (that frame's rotation_lag frames
        # after it), so frames read later are used, no latency added. 0: each frame's own (chosen on the validation
        # cases: README, *How it works*, step 4)
        scale_ahead = settings.get("scale_ahead", 0)
        if not (isinstance(scale_ahead, (int, np.integer)) and not isinstance(scale_ahead, bool) and
                0 <= scale_ahead <= 30):
            raise ValueError(f"{folder / 'runtime.json'}: scale_ahead must be a whole number of frames from 0 to 30, "
                             f"got {scale_ahead!r}")
        self.scale_ahead = int(scale_ahead)
        # the root rule's scale from floor contact (a percentile, or None: the leg ratio alone): the ratio of the
        # target's pelvis height above its own lowest point, posed as SMRM poses it, to the source's smoothed
        # pelvis height above its scan's lowest point, a running percentile over the first HEIGHT_FRAMES
        # frames; the root's scale is then the weighted geometric mean of the leg ratio's and this one (the weight
        # of this one: contact_weight, 0.5 by default). Bent legs bend both bodies alike, so unlike a T-pose
        # height this holds in a crouched walk too
        self.contact_scale = ranged("contact_scale", None, 100, "a percentile from 0 to 100 or null")
        self.contact_weight = ranged("contact_weight", CONTACT_WEIGHT, 1, "a fraction from 0 to 1")
        # the root's height from floor contact (a fraction, or None: off): the root is raised or lowered this
        # fraction of the way to where the target's lowest vertex, posed as SMRM poses it, is the source scan's
        # lowest point times the root's scale (SPEC 5's rule scales the whole motion, the floor contact with it)
        self.floor_contact = ranged("floor_contact", None, 1, "a fraction from 0 to 1 or null")
        if floor_contact is not None:       # the argument in place of runtime.json's; 0 is off
            if not 0 <= float(floor_contact) <= 1:
                raise ValueError(f"floor_contact must be a fraction from 0 to 1, got {floor_contact}")
            self.floor_contact = float(floor_contact)
        if self.floor_contact == 0:         # nothing to move: no posing for it
            self.floor_contact = None
        self.skin = networks.SKIN(*load(folder, "skin"))
        # a linear correction of SKR's reading of the T-pose, from the T-pose's shape (None: SKR's reading)
        self.refiner = RestRefiner(folder / "rest_refiner.npz", folder / "skr.safetensors",
                                   (self.n_points, self.target_samples)) if (folder / "rest_refiner.npz").exists() else None
        # and a learned one (an MLP) of SKR's source joints, frame by frame, from the joints (None: SKR's joints as
        # smoothed)
        # (source_refiner=False: without it, to fit it again for other SKR weights)
        self.source_refiner = SourceRefiner(folder / "source_refiner.npz", folder / "skr.safetensors") \
            if source_refiner and (folder / "source_refiner.npz").exists() else None
        # and one from the scan points around each joint (a small PointNet, after the source refiner; None: the
        # joints as that gives them). It reads the source refiner's joints: without that refiner (source_refiner
        # =False, to fit it again), without this one too
        src_file = folder / "source_refiner.npz"
        self.point_refiner = PointRefiner(folder / FIRST, folder / "skr.safetensors",
                                          src_file if src_file.exists() else None, None) \
            if point_refiner and (source_refiner or not src_file.exists()) and \
            (folder / FIRST).exists() else None
        # and a second one fitted after it, on the same subsample (second_point_refiner=False: without it, to fit
        # it again; without the first, without it too)
        self.point_refiner_2 = PointRefiner(folder / SECOND, folder / "skr.safetensors",
                                            src_file if src_file.exists() else None, folder / FIRST) \
            if self.point_refiner is not None and second_point_refiner and (folder / SECOND).exists() else None
        if self.point_refiner_2 is not None and self.point_refiner_2.points != self.point_refiner.points:
            raise ValueError(f"{folder / SECOND} reads a subsample of {self.point_refiner_2.points} points, the first "
                             f"point refiner one of {self.point_refiner.points}: fit it again")
        # the point refiners' correction (their joints less the ones they read), frame by frame, as an exponential
        # moving average with this weight on the frame's own (1: off). Their corrections are per frame, from a
        # fresh subsample of each scan, and jitter from frame to frame more than the joints they correct; what SKR
        # gets wrong changes slowly with the pose. Causal: no latency of its own (chosen on the validation cases:
        # README, *How it works*, step 2)
        self.point_smoothing = ranged("point_smoothing", 1.0, 1, "a fraction from 0.05 to 1", bottom=0.05, null=False)
        V = check_target(target_points)
        self.vertices = V
        clouds = self._target_clouds(V, faces)
        self.rest_joints = self._skeleton_of(clouds)
        # the heading (nets.core.ik.heading) a skeleton has in SKR's canonical frame, 0 or pi by how the frame
        # puts the front: read off the target's T-pose, whose front the frame's sign rule gets right
        self.canonical_heading = self._canonical_heading(clouds[0])
        self.weights = np.concatenate([networks.prune_weights(self.skin(V[None, a:a + SKIN_VERTICES],
                                                                        self.rest_joints[None])[0])
                                       for a in range(0, len(V), SKIN_VERTICES)])
        self.basis = SkinningBasis(V, self.weights)        # LBS of a frame is then one product
        # and, for stepping, one per worker thread over its share of the vertices
        self.vertex_parts = _split(len(V), WORKERS) if len(V) >= 4096 else [slice(0, len(V))]
        self.basis_parts = [SkinningBasis(V[sl], self.weights[sl]) for sl in self.vertex_parts]
        self.rest_leg = float(leg_length(self.rest_joints))
        self.reset()

    @staticmethod
    def _height_model(m, folder):
        """runtime.json's ``height_model`` ({quantiles, weights, bias}: log height = features . weights + bias,
        :func:`height_features`), checked; None if absent."""
        if m is None:
            return None
        bad = ValueError(f"{folder / 'runtime.json'}: height_model must hold quantiles (percentiles from 0 to 100), "
                         f"{len(BONE_GROUPS)} weights per quantile and a bias")
        try:
            q, w, b = (np.asarray(m[k], np.float64) for k in ("quantiles", "weights", "bias"))
        except (KeyError, TypeError, ValueError):
            raise bad from None
        if q.ndim != 1 or not len(q) or not np.isfinite(q).all() or ((q < 0) | (q > 100)).any() \
                or w.shape != (len(BONE_GROUPS) * len(q),) or b.shape != () or not (np.isfinite(w).all() and np.isfinite(b)):
            raise bad
        return [float(v) for v in q], w, float(b)

    def target_skeleton(self, V, faces) -> np.ndarray:
        """SKR on the T-pose target: the mean over several point samples and their mirror images, then the
        weights folder's ``rest_refiner.npz`` if it has one (:mod:`nets.runtime.rest_refine`)."""
        return self._skeleton_of(self._target_clouds(V, faces))

    def _target_clouds(self, V, faces) -> list:
        return target_clouds(V, faces, self.n_points, self.target_samples)

    def _skeleton_of(self, clouds: list) -> np.ndarray:
        """SKR's reading, then the refiner's, if there is one and the clouds are of the reading it was fitted
        on: a point-cloud target with fewer points than ``target_points`` keeps SKR's reading (in a scratch
        check, not recorded, the refiner moved the joints of the demo target cut to 1,000 points away from the
        full mesh's reading)."""
        J = skeleton_of(self.skr, clouds)
        if self.refiner is None or min(len(c) for c in clouds) < self.n_points:
            return J
        return self.refiner(np.concatenate(clouds), J)

    def _canonical_heading(self, cloud) -> float:
        _, _, cos, sin = self.skr.canonical_frame(cloud[None])
        d = heading(self.rest_joints) - np.arctan2(sin[0, 0], cos[0, 0])
        return 0.0 if np.cos(d) > 0 else float(np.pi)

    def reset(self) -> None:
        """Start a new sequence."""
        self.state, self.prev, self.frame, self.legs, self.chosen = None, None, 0, [], None
        self.bones: list = []           # the source's bone-group lengths, frame by frame (with height_model)
        self.floors: list = []          # the lowest point of each of the first HEIGHT_FRAMES scans
        self.pelvis: list = []          # the smoothed pelvis's height above it, frame by frame
        self.point_clouds: list = []    # the point refiner's subsamples of the scans not yet retargeted
        self.point_filter = self.new_point_filter()     # point_smoothing's running correction
        self.ankles: list = []          # height_rule "bones": the lower ankle's height above it, frame by frame
        self.drops: list = []           # and the pelvis's height above the hips' midpoint
        self.pending = np.empty((0, self.hypotheses, 22, 3), np.float32)    # readings before the first choice
        # with head_twist: each scan until its frame's refined joints are known, then the frame's reading of the
        # head (head_axis) until the frame comes out
        self.head_scans: list = []
        self.head_readings: list = []
        if self.head is not None:
            self.head.reset()
        self.smoother = LagSmoother(self.latency, width=self.latency_width)
        self.block = FOLLOW_BLOCK        # frames the next block of following frames reads at once
        self.rotation_smoother = LagSmoother(self.rotation_lag, degree=self.rotation_degree, width=self.rotation_width)
        # the root's local linear fit over root_lag of those frames (its weights: _roots_out fits the roots with them)
        self.root_smoother = LagSmoother(min(self.root_lag, self.rotation_lag), degree=1)
        # the source joints that swing_after turns the rotations to, smoothed with the rotations' lag
        self.swing_smoother = LagSmoother(self.rotation_lag, degree=1, width=self.swing_after_width)
        # the source joints of the frames whose rotations are still being smoothed
        self.held_raw = np.empty((0, 22, 3), np.float32)
        # each frame's root as a function of the root's scale S, S * P - (0, 0, D): rows [P, D, S] (S the frame's
        # own scale) from frame self.placed_base on, self.n_placed frames placed, self.n_out given out
        self.held_place = np.empty((0, 5), np.float64)
        self.placed_base = self.n_placed = self.n_out = 0
        self.n_in = 0                   # frames that have entered _retarget (for the contact scale)
        self.scan_floors: list = []     # with floor_contact, the lowest point of each scan not yet retargeted
        self.contacts: list = []        # the contact ratios of the first HEIGHT_FRAMES frames
        self.contact = None             # and their running percentile
        self.q_last = None              # the last rotations pushed, for the sign continuity of the quaternions
        # (1, 0) passes positions through unchanged: no filter then
        self.root_filter = RootFilter(*self.root_filter_args) if tuple(self.root_filter_args) != (1, 0) else None
        self.source_filter = RootFilter(*self.joint_filter) if self.joint_filter[0] < 1 else None
        if self.source_refiner is not None:     # a temporal source refiner forgets the frames it kept
            self.source_refiner.reset()

    @_one_blas      # (called by push, and by the tuner and the windows builder, which must read as the runtime does)
    def _scan_joints(self, scans, flush: bool = False) -> np.ndarray:
        """The chosen SKR joints (T, 22, 3) of the frames whose choice is made: the first choice waits for
        :meth:`first_frames` readings (or the end of the sequence), which the lag smoother holds anyway."""
        f0 = self.frame
        full = [check_points(s, f"scan {f0 + i}") for i, s in enumerate(scans)]
        # each scan's lowest point, once: the root rule reads the first HEIGHT_FRAMES, the floor contact all
        lows = [float(s[:, 2].min()) for s in full] if self.floor_contact is not None else \
            [float(s[:, 2].min()) for s in full[:max(HEIGHT_FRAMES - len(self.floors), 0)]]
        self.floors += lows[:max(HEIGHT_FRAMES - len(self.floors), 0)]
        if self.floor_contact is not None:
            self.scan_floors += lows
        pts = [subsample(s, self.scan_points, f0 + i) for i, s in enumerate(full)]
        if self.point_refiner is not None:      # its own subsample of each scan, held until the frame is retargeted
            self.point_clouds += [subsample(s, self.point_refiner.points, f0 + i + POINT_SEED) for i, s in enumerate(full)]
        self.frame += len(pts)
        if self.head is not None:       # held (the caller's arrays) until the frame's refined joints are known
            self.head_scans += full
        if self.follow and self.chosen is not None:
            return self._follow(pts)
        k = max(self.first_frames() - len(self.pending), 0)     # the scans the first choice still needs
        if self.follow and k < len(pts):    # they complete it: the rest are read following it
            first = self._choose_readings(pts[:k], flush)
            return np.concatenate([first, self._follow(pts[k:])])
        return self._choose_readings(pts, flush)

    def _choose_readings(self, pts: list, flush: bool) -> np.ndarray:
        H = self._readings(pts) if pts else np.empty((0, self.hypotheses, 22, 3), np.float32)
        if self.chosen is None and self.hypotheses > 1:
            self.pending = np.concatenate([self.pending, H])
            if len(self.pending) < self.first_frames() and not flush:
                return np.empty((0, 22, 3), np.float32)
            H, self.pending = self.pending, self.pending[:0]
        return self._choose(H)

    def _follow(self, pts: list) -> np.ndarray:
        """After the first choice, :attr:`follow` SKR readings a scan: the scan (and with 2, its mirror image,
        x -> -x about the centroid, the joints mirrored back), the canonical frame's heading, which the frame
        knows only up to half a turn, taken as the one of the two that agrees with the previous frame's
        skeleton (a body turns little in a frame) rather than by the frame's own front/back rule, which some
        posed scans fool; two readings are then chosen between and averaged as :meth:`_choose` does.

        Each turn depends on the skeleton chosen the frame before, so frames are settled in order; but a
        block of consecutive frames goes through SKR at once (:meth:`_follow_block`), each frame's turn
        guessed from the frame before's heading and checked once that frame is chosen: the result is
        the frame-by-frame one."""
        out = np.empty((len(pts), 22, 3), np.float32)
        i = 0
        while i < len(pts):
            j = i + 1
            while j < len(pts) and j - i < self.block and len(pts[j]) == len(pts[i]):
                j += 1
            n = self._follow_block(np.stack(pts[i:j]), out[i:j])
            # a block cut short wasted the readings after the cut: while guesses go wrong, smaller blocks
            self.block = max(1, self.block // 2) if n < j - i else min(FOLLOW_BLOCK, 2 * self.block)
            i += n
        return out

    def _follow_block(self, P: np.ndarray, out: np.ndarray) -> int:
        """Scans (T, N, 3) of consecutive frames -> their chosen skeletons written to ``out`` (T, 22, 3), in
        order, up to the first frame whose guessed turn proves wrong; returns how many frames were settled
        (at least one: the first frame's turn is known, from :attr:`chosen`).

        The turn of a frame is its canonical heading or that plus half a turn, whichever lies within a
        quarter turn of the previous skeleton's heading; for the block's later frames that skeleton is not
        known yet, and the previous frame's turned canonical heading stands in for its heading (the two
        agree whenever that frame's turn was right; checked below, frame by frame)."""
        T = len(P)
        clouds, centre, frames = [P], None, [self.skr.canonical_frame(P)]
        if self.follow == 2:
            Pm, centre = _mirror(P)
            clouds.append(Pm)
            frames.append(mirrored_frame(*frames[0]))
        angles = [np.arctan2(sin[:, 0], cos[:, 0]) for (_, _, cos, sin) in frames]

        def turned(a, psi, k):              # the frame's own rule: is a turned to face as heading psi?
            want = psi if k == 0 else -psi     # the mirror image of a skeleton heading psi heads -psi
            return bool(np.cos(a + self.canonical_heading - want) < 0)
        guesses = []
        psi0 = heading(self.chosen)
        for k, a in enumerate(angles):
            g = np.empty(T, bool)
            g[0] = turned(a[0], psi0, k)
            for t in range(1, T):       # the previous frame's turned heading, in the place of its skeleton's
                g[t] = np.cos(a[t] - a[t - 1] - np.pi * g[t - 1]) < 0
            guesses.append(g)
        batch = []
        for (cc, ss, cos, sin), g in zip(frames, guesses):
            sign = np.where(g, -1, 1).astype(cos.dtype)[:, None]
            batch.append((cc, ss, cos * sign, sin * sign))
        frame = tuple(np.concatenate(parts) for parts in zip(*batch))
        J = self._skr(np.concatenate(clouds), frame).reshape(len(clouds), T, 22, 3)
        for t in range(T):
            if t and any(turned(angles[k][t], heading(self.chosen), k) != guesses[k][t] for k in range(len(clouds))):
                return t                     # a wrong guess: this frame starts the next block
            if self.follow == 1:
                out[t] = self.chosen = J[0, t]
                continue
            Jt = J[:, t].copy()
            Jt[1:] = _mirror_back(Jt[1:], centre[t])
            out[t] = self._choose(Jt[None])[0]
        return T

    def _skr(self, P: np.ndarray, frame: tuple) -> np.ndarray:
        """SKR on clouds (B, N, 3) in their canonical frames, the batch split over the worker threads (numpy
        releases the GIL: the shipped settings' two readings of a scan took 3.14 ms against 3.91 in one call,
        ``docs/benchmark.md``)."""
        parts = _split(len(P), WORKERS)
        if len(parts) < 2 or not _threads_ok():
            return self.skr(P, frame=frame)
        return np.concatenate(_map(lambda sl: self.skr(P[sl], frame=tuple(f[sl] for f in frame)), parts))

    def first_frames(self) -> int:
        """How many frames the first choice among the hypotheses looks at: latency + 1 (the lag smoother
        gives out nothing before that many scans are in, so the wait adds no delay)."""
        return self.latency + 1

    def _readings(self, pts: list) -> np.ndarray:
        """The frames' point sets -> SKR's readings (T, hypotheses, 22, 3): frames of equal point count go
        through SKR together, CHUNK at a time, in threads."""
        H = np.empty((len(pts), self.hypotheses, 22, 3), np.float32)
        sizes = np.array([len(p) for p in pts])
        chunks = [idx[s:s + CHUNK] for m in np.unique(sizes) for idx in [np.nonzero(sizes == m)[0]]
                  for s in range(0, len(idx), CHUNK)]
        for idx, h in zip(chunks, _map(lambda idx: self._hypotheses(np.stack([pts[i] for i in idx])), chunks)):
            H[idx] = h
        return H

    def _hypotheses(self, P: np.ndarray) -> np.ndarray:
        """(B, N, 3) scans -> (B, H, 22, 3) SKR readings: as they are, turned half a turn in SKR's canonical
        frame (front and back swapped: the one thing that frame leaves to the network), and the same for
        the mirror image (x -> -x about the centroid; joints mirrored back, left <-> right). All readings go
        through SKR in one batch (each cloud's frame computed once, the half turn being its heading's
        negation): one call on (H B, N, 3) is faster than H calls on (B, N, 3), ``docs/benchmark.md``."""
        B = len(P)
        clouds, frames = [P], [self.skr.canonical_frame(P)]
        if self.hypotheses > 2:
            Pm, c = _mirror(P)
            clouds.append(Pm)
            frames.append(mirrored_frame(*frames[0]))
        if self.hypotheses > 1:       # each cloud as it is, then turned half a turn: (P, P', Pm, Pm')
            clouds = [x for x in clouds for _ in (0, 1)]
            frames = [f for (cc, ss, co, si) in frames for f in ((cc, ss, co, si), (cc, ss, -co, -si))]
        frame = tuple(np.concatenate(parts) for parts in zip(*frames))
        J = self._skr(np.concatenate(clouds), frame).reshape(self.hypotheses, B, 22, 3)
        if self.hypotheses > 2:
            J[2:] = _mirror_back(J[2:], c)
        return np.ascontiguousarray(np.swapaxes(J, 0, 1))

    def _choose(self, H: np.ndarray) -> np.ndarray:
        """Online choice among the hypotheses (B, H, 22, 3): the one whose root-relative pose is nearest the
        previous frame's choice (a body turns and moves little in a frame), averaged with those within
        :data:`CLOSE` (or ``runtime.json``'s ``close``) of it. The first frame starts from the reading that
        :meth:`_first_choice` picks over the first :meth:`first_frames` frames of ``H``, averaged with those
        within ``close`` of it: a reading and its front/back swap are never averaged."""
        if H.shape[1] == 1:
            if len(H):
                self.chosen = H[-1, 0]
            return H[:, 0]
        out = np.empty(H.shape[:1] + H.shape[2:], np.float32)
        for t in range(len(H)):
            rel = H[t] - H[t, :, :1]
            if self.chosen is None:
                ref = rel[self._first_choice(H[:self.first_frames()])]
            else:
                ref = self.chosen - self.chosen[:1]
            d = np.linalg.norm(rel - ref, axis=-1).mean(-1)
            close = d <= d.min() + self.close
            out[t] = self.chosen = H[t][close].mean(0)
        return out

    @staticmethod
    def _first_choice(H: np.ndarray) -> int:
        """The reading of the first frame to start from, given the first K frames' readings (K, H, 22, 3): the
        start of the path through the readings (one a frame) whose root-relative poses change least from
        frame to frame (a Viterbi pass), ties (and K = 1) broken by the medoid of the first frame's readings.
        (With the first frame's medoid alone, the bundled demo started from a reading with the right forearm
        across the belly, which two frames later no reading showed.)"""
        rel = H - H[:, :, :1]
        cost = np.linalg.norm(rel[0][:, None] - rel[0][None], axis=-1).mean(-1).sum(1) * 1e-3   # the medoid
        start = np.arange(H.shape[1])
        for t in range(1, len(H)):
            step = np.linalg.norm(rel[t - 1][:, None] - rel[t][None], axis=-1).mean(-1)        # (from, to)
            total = cost[:, None] + step
            best = total.argmin(0)
            cost, start = total[best, np.arange(H.shape[1])], start[best]
        return int(start[cost.argmin()])

    def _source_heights(self, src) -> np.ndarray:
        """The source pelvis height in T-pose for each of the next frames (running percentile, then frozen)."""
        out = np.empty(len(src), np.float32)
        for i, leg in enumerate(leg_length(src)):
            if len(self.legs) < HEIGHT_FRAMES:
                if self.pelvis_height is not None:      # the frame's floor: its scan's lowest point
                    self.pelvis.append(float(src[i, 0, 2]) - self.floors[len(self.legs)])
                    self.above = float(np.percentile(self.pelvis, self.pelvis_height))
                if self.height_rule == "bones":
                    drop, ankle = column_ends(src[i].astype(np.float64), self.floors[len(self.legs)])
                    self.drops.append(float(drop))
                    self.ankles.append(float(ankle))
                self.legs.append(float(leg))
                self.leg = float(np.percentile(self.legs, self.height_quantile))
                if self.height_rule == "bones":
                    self.column = self.height_bias * (self.leg + float(np.median(self.drops)) +
                                                      float(np.percentile(self.ankles, ANKLE_QUANTILE)))
                if self.height_model is not None:
                    q, w, b = self.height_model
                    self.bones.append(bone_group_lengths(src[i].astype(np.float64)))
                    self.modelled = float(np.exp(height_features(self.bones, q) @ w + b))
            out[i] = self.modelled if self.height_model is not None else self.column \
                if self.height_rule == "bones" else self.rest_joints[0, 2] * self.leg / self.rest_leg
            if self.pelvis_height is not None:
                out[i] = 0.5 * (out[i] + self.above)
        return out

    def _retarget(self, src: np.ndarray) -> dict:
        """src (T, 22, 3) source joints of the next T frames (smoothed) -> the outputs of those frames."""
        if not len(src):
            return self._frames_out(np.empty((0, 22, 4), np.float32), src, None)
        unrefined = src
        src = self._refined_after(src)      # SKR's errors that repeat from frame to frame
        src = self._point_refined(src)     # and what the scan's points around each joint show
        raw = src
        if self.head is not None:           # the head's turn, read on the whole scan with the refined joints
            if len(self.head_scans) < len(src):
                raise RuntimeError(f"the head twist holds {len(self.head_scans)} scans for {len(src)} frames")
            scans, self.head_scans = self.head_scans[:len(src)], self.head_scans[len(src):]
            self.head_readings += [head_axis(p, j) for p, j in zip(scans, src)]
        if self.source_filter is not None:    # SKR's per-frame jitter, causally smoothed as in training
            src = self.source_filter.run(src)
        heights = self._source_heights(unrefined if self.height_joints == "unrefined" else src)
        prev = src[:1] if self.prev is None else self.prev
        # one SMRM call over the T frames (the GRU runs frame by frame inside), each frame with the source
        # height a stepping caller has at that frame
        q, _, self.state = self.smrm(src[None], prev, heights[None], self.rest_joints[None], self.state)
        q = self.corrected(q[0], src)
        self.prev = src[-1:]
        root = src[:, 0] if self.root_filter is None else self.root_filter.run(src[:, 0])
        scale = self.rest_joints[0, 2] / heights.astype(np.float64)
        return self._frames_out(q, raw, lambda posed: self._placed(posed, root, scale, src))

    def _placed(self, posed, root, scale, src) -> np.ndarray:
        """The frames' roots by the root rule, as functions of the root's scale: rows (T, 5) [P, D, S], the root
        being S * P - (0, 0, D) and S the frame's own scale (the leg ratio's, ``scale`` (T,), turned by the contact
        scale where runtime.json asks); the floor contact (where asked) raises or lowers the root toward where the
        target's lowest vertex is its scan's lowest point times S, which is linear in S. ``root`` (T, 3): the
        source's (filtered) pelvis, before the scale; ``posed`` (T, 22, 4): the frames' rotations as they pose
        the target (SMRM's, turned by swing_after toward the source joints of the frames pushed, see
        :meth:`_frames_out`); ``src``: their smoothed source joints (T, 22, 3)."""
        low = self._lowest(posed) if self.floor_contact is not None else None
        pelvis, scale = np.asarray(root, np.float64), np.asarray(scale, np.float64)
        if self.contact_scale is not None:
            scale = scale * self._contact_factor(posed, scale, src, low)
        P, D = pelvis.copy(), np.zeros(len(pelvis))
        if self.floor_contact is not None:
            # z + fc (S floor - (z + low)) with z = S pelvis_z: S ((1 - fc) pelvis_z + fc floor) - fc low
            floor = np.asarray(self.scan_floors[:len(pelvis)], np.float64)
            self.scan_floors = self.scan_floors[len(pelvis):]
            P[:, 2] = (1 - self.floor_contact) * pelvis[:, 2] + self.floor_contact * floor
            D = self.floor_contact * low
        return np.concatenate([P, D[:, None], scale[:, None]], 1)

    def _roots_out(self, n: int) -> np.ndarray:
        """The roots (n, 3) of the next n frames to come out, from the rows :meth:`_placed` held: each through the
        root smoother's local linear fit over the frames within its lag (those placed), every frame k of the
        window taking the scale S of frame min(k + scale_ahead, t + rotation_lag, the last frame placed) (the
        root is linear in S, so this is the fit of those roots)."""
        ts = self.n_out + np.arange(n)
        lag, rows = self.root_smoother.lag, self.held_place
        last = np.minimum(ts + self.rotation_lag, self.n_placed - 1)
        past, future = np.minimum(ts, lag), np.minimum(lag, self.n_placed - 1 - ts)
        out = np.empty((n, 3), np.float64)
        for a, b in set(zip(past.tolist(), future.tolist())):     # frames with the same window shape at once
            sel = (past == a) & (future == b)
            ks = ts[sel, None] + np.arange(-a, b + 1)[None]                            # (m, window)
            S = rows[np.minimum(ks + self.scale_ahead, last[sel, None]) - self.placed_base, 4]
            root = _root_at(rows[ks - self.placed_base], S)
            out[sel] = np.tensordot(self.root_smoother.coefficients(a, b), root, axes=([0], [1]))
        self.n_out += n
        drop = max(0, self.n_out - lag - self.placed_base)       # rows no window will need again
        self.held_place, self.placed_base = self.held_place[drop:], self.placed_base + drop
        return out.astype(np.float32)

    def _lowest(self, q, n: int | None = None) -> np.ndarray:
        """The height of the target's lowest vertex below its root (n,) in the first n (default all) of the
        frames' rotations q (T, 22, 4), CHUNK frames at a time (memory)."""
        n = len(q) if n is None else n
        low = np.empty(n)
        if n:
            J0, G = forward_kinematics(q[:n], np.zeros((n, 3), np.float32), self.rest_joints)
            for a in range(0, n, CHUNK):
                b = min(a + CHUNK, n)
                low[a:b] = self.basis.lowest(G[a:b], J0[a:b], self.rest_joints)
        return low

    def corrected(self, q, src):
        """SMRM's rotations (T, 22, 4) turned :attr:`swing` of the way to the bone directions of the source
        joints src (T, 22, 3) it read (:func:`nets.core.ik.correct_swing`)."""
        return correct_swing(q, src, self.rest_joints, self.swing).astype(np.float32) if self.swing else q

    def settled(self, q, joints, rest=None):
        """Rotations (T, 22, 4) turned :attr:`swing_after` of the way, joint by joint (a slerp of each local
        rotation), to those that put the bones on the source joints (T, 22, 3) (``correct_swing`` at weight 1)
        of the target's skeleton (``rest``, by default its rest joints as the runtime read them)."""
        full = correct_swing(q, joints, self.rest_joints if rest is None else rest, 1.0)
        return quat.slerp(q, full, self.swing_after).astype(np.float32)

    def _contact_factor(self, q, scale, src, low=None) -> np.ndarray:
        """The factors (T,) by which the contact scale (``contact_scale``) turns the frames' leg-ratio scales
        (T,), given the frames' rotations (T, 22, 4), their
        smoothed source joints (T, 22, 3) and, if already posed, the target's lowest point below the root in
        each frame (T,) (:meth:`_lowest`). A frame
        counts while the source's pelvis is at least CONTACT_ABOVE of its estimated T-pose height above the
        scan's lowest point (not lying or sitting on the floor); the scale is turned by the clipped ratio of the
        two scales (at most CONTACT_RANGE either way) to the power ``contact_weight``."""
        idx = self.n_in + np.arange(len(q))
        self.n_in += len(q)
        n = int(np.clip(min(HEIGHT_FRAMES, len(self.floors)) - idx[0], 0, len(q)))   # frames still read
        low = self._lowest(q, n) if low is None else low
        factor = np.ones(len(q))
        for t, i in enumerate(idx.tolist()):
            if t < n:
                above = float(src[t, 0, 2]) - self.floors[i]
                if above > CONTACT_ABOVE * self.rest_joints[0, 2] / scale[t] and low[t] < 0:
                    self.contacts.append(-float(low[t]) / above)
                    self.contact = float(np.percentile(self.contacts, self.contact_scale))
            if self.contact is not None:
                factor[t] = np.clip(self.contact / scale[t], 1 / CONTACT_RANGE, CONTACT_RANGE) ** self.contact_weight
        return factor

    def _frames_out(self, q, raw, place, flush: bool = False) -> dict:
        """SMRM's rotations (T, 22, 4) of the frames pushed, with their source joints (T, 22, 3), through the
        rotation smoother, with swing_after turned toward the source joints smoothed alike (:meth:`settled`),
        their roots (``place``, given the rotations as they pose the target, see below, -> rows (T, 5) of
        :meth:`_placed`) through the root smoother at the scales of :meth:`_roots_out`, then FK: the outputs of the frames that are final (``flush``: all that are held).
        ``place`` is called only when frames are pushed (None will do when none are).

        The floor contact and the contact scale pose the target as it will come out, so with swing_after
        turned to the source joints (here those of the frames pushed, unsmoothed: the roots they set are
        smoothed afterwards); both turns are one :meth:`settled` call, the frames pushed and the frames out
        stacked (most of a turn's time is per call, in its steps down the tree, not per frame)."""
        pushed = q
        if self.rotation_lag:
            if len(q):
                q = quat.continuous(q, self.q_last)     # each joint's sign continuous, for the smoother
                self.q_last = q[-1]
                self.held_raw = np.concatenate([self.held_raw, raw])
                aim = self.swing_smoother.push(raw) if self.swing_after else None
                q = self.rotation_smoother.push(q)
            else:
                aim = np.empty((0, 22, 3), np.float32) if self.swing_after else None
            if flush:
                q = np.concatenate([q.reshape(-1, 22, 4), self.rotation_smoother.flush().reshape(-1, 22, 4)])
                if self.swing_after:
                    aim = np.concatenate([aim.reshape(-1, 22, 3), self.swing_smoother.flush().reshape(-1, 22, 3)])
            q = quat.normalize(q).astype(np.float32)
        else:
            aim = raw            # no rotation lag: nothing to smooth the joints over without latency of their own
        posed = pushed
        if self.swing_after:
            place_turned = len(pushed) and (self.floor_contact is not None or self.contact_scale is not None)
            if not self.rotation_lag:       # the frames out are the frames pushed: one turn serves both
                posed = q = self.settled(q, aim) if len(q) else q
            elif place_turned and len(q):
                both = self.settled(np.concatenate([pushed, q]), np.concatenate([raw, aim]))
                posed, q = both[:len(pushed)], both[len(pushed):]
            elif place_turned:
                posed = self.settled(pushed, raw)
            elif len(q):
                q = self.settled(q, aim)
        placed = place(posed) if len(pushed) else np.empty((0, 5), np.float64)
        if self.rotation_lag:       # the roots of the frames out, smoothed, their scales as known now
            self.held_place = np.concatenate([self.held_place, placed])
            self.n_placed += len(placed)
            n = len(q)
            root, raw = self._roots_out(n), self.held_raw[:n]
            self.held_raw = self.held_raw[n:]
        else:                       # each frame out as it is placed, at its own scale
            root = _root_at(placed, placed[:, 4]).astype(np.float32)
        if not len(q):
            return {**{k: np.empty((0, *s), np.float32) for k, s in PER_FRAME_SHAPES.items()},
                    "_G": np.empty((0, 22, 3, 3), np.float32)}
        joints, G = forward_kinematics(q, root, self.rest_joints)
        if self.head is not None and len(self.head_readings) >= len(q):   # (a replay of this stage alone, such as
            # the tuner's, has no readings: its heads stay SMRM's) the head is a leaf: its turn moves no joint,
            # only its own vertices
            readings, self.head_readings = self.head_readings[:len(q)], self.head_readings[len(q):]
            q, G = self.head.apply(q, G, readings)
            q, G = q.astype(np.float32, copy=False), G.astype(np.float32, copy=False)
        return {"joints": joints.astype(np.float32), "rotations": q, "root": root, "source_joints": raw, "_G": G}

    @_one_blas
    def pose_vertices(self, out: dict, start: int = 0, stop: int | None = None) -> np.ndarray:
        """The retargeted target's vertices (F, V, 3) for frames start:stop of a :meth:`_retarget` result."""
        G, J = out["_G"][start:stop], out["joints"][start:stop]
        # one product with the target's skinning basis (nets.core.kinematics.SkinningBasis; the fastest of the
        # three forms measured in docs/benchmark.md), CHUNK frames at a time in threads; fewer on a large target,
        # whose blended maps (12 floats a vertex and frame) would otherwise take 168 MB a call (docs/memory.md)
        step = max(1, min(CHUNK, BLEND_FLOATS // (12 * max(len(self.vertices), 1))))
        res = np.empty((len(G), len(self.vertices), 3), np.float32)
        if 0 < len(G) < CHUNK and len(self.basis_parts) > 1 and _threads_ok():     # a frame or a few (stepping): split the vertices

            def part(i):
                sl = self.vertex_parts[i]
                for a in range(0, len(G), step):
                    res[a:a + step, sl] = self.basis_parts[i].blend(G[a:a + step], J[a:a + step], self.rest_joints)
            _map(part, list(range(len(self.basis_parts))))
            return res

        def chunk(a):
            res[a:a + step] = self.basis.blend(G[a:a + step], J[a:a + step], self.rest_joints)
        _map(chunk, list(range(0, len(G), step)))
        return res

    @_one_blas
    def push(self, scans) -> dict:
        """The next scans (list of (N_t, 3)) -> the outputs of the frames that became final (without
        vertices, see :meth:`pose_vertices`): with L = latency + rotation_lag, frame t comes out once scan
        t + L is in, and the last L frames at :meth:`finish`."""
        out = self._retarget(self.smoother.push(self._refined_first(self._scan_joints(scans))))
        # the scans of this call that head_twist still holds (the lag's few frames) are the caller's arrays: copied,
        # since the caller may reuse them once the call returns
        n = len(self.head_scans)
        for i in range(max(0, n - len(scans)), n):
            self.head_scans[i] = np.array(self.head_scans[i], np.float32)
        return out

    def _refined_first(self, joints: np.ndarray) -> np.ndarray:
        """SKR's chosen readings (T, 22, 3) through the source refiner when ``refine_first`` is set."""
        if self.source_refiner is None or not self.refine_first or not len(joints):
            return joints
        return self.source_refiner(joints)

    def _refined_after(self, joints: np.ndarray) -> np.ndarray:
        """The lag smoother's joints (T, 22, 3) through the source refiner unless ``refine_first`` is set."""
        if self.source_refiner is None or self.refine_first:
            return joints
        return self.source_refiner(joints)

    def _point_refined(self, joints: np.ndarray) -> np.ndarray:
        """The next frames' refined joints (T, 22, 3) through the point refiner, with their scans' subsamples
        (held since :meth:`_scan_joints` read them), if the weights folder has one, then through the second one
        (``point_refiner_2.npz``) on the same subsamples if it has that too; their correction smoothed over the
        frames by ``point_smoothing`` where that is below 1."""
        if self.point_refiner is None or not len(joints):
            return joints
        if len(self.point_clouds) < len(joints):
            raise RuntimeError(f"the point refiner holds {len(self.point_clouds)} scans for {len(joints)} frames")
        pts, self.point_clouds = self.point_clouds[:len(joints)], self.point_clouds[len(joints):]

        def refined(sl):        # each frame on its own (no state), so a long call's frames go over the threads
            out = self.point_refiner(pts[sl], joints[sl])
            return out if self.point_refiner_2 is None else self.point_refiner_2(pts[sl], out)
        parts = _split(len(joints), WORKERS) if len(joints) >= 2 * CHUNK else [slice(None)]
        out = np.concatenate(_map(refined, parts))
        if self.point_filter is None:
            return out
        d = out.astype(np.float64) - joints
        return (joints + np.stack([self.point_filter(c) for c in d])).astype(np.float32)     # the average in float64

    @property
    def point_smoothing(self) -> float:
        """The weight of each frame's own correction in the point refiners' running average (1: off); setting it
        starts the average again."""
        return self._point_smoothing

    @point_smoothing.setter
    def point_smoothing(self, a: float) -> None:
        self._point_smoothing = float(a)
        self.point_filter = self.new_point_filter()

    def new_point_filter(self) -> RootFilter | None:
        """A fresh running average of the point refiners' corrections (``point_smoothing`` < 1; else None): the
        alpha-beta filter with beta 0, c_t = c_(t-1) + point_smoothing (d_t - c_(t-1)), c_0 = d_0."""
        return RootFilter(self._point_smoothing, 0.0) if self._point_smoothing < 1 else None

    @_one_blas
    def finish(self, vertices: bool = True) -> dict:
        """The end of the sequence: the outputs of the frames still held (latency + rotation_lag of them)."""
        a = self._retarget(np.concatenate([self.smoother.push(self._refined_first(self._scan_joints([], flush=True)))
                                           .reshape(-1, 22, 3),
                                           self.smoother.flush().reshape(-1, 22, 3)]))
        b = self._frames_out(np.empty((0, 22, 4), np.float32), np.empty((0, 22, 3), np.float32), None, flush=True)
        if self.point_clouds:       # every frame retargeted has taken its scan's subsample
            raise RuntimeError(f"the point refiner still holds {len(self.point_clouds)} scans at the end")
        if self.head_scans or self.head_readings:      # every frame out has taken its head's reading
            raise RuntimeError(f"the head twist still holds {len(self.head_scans)} scans and "
                               f"{len(self.head_readings)} readings at the end")
        out = {k: np.concatenate([a[k], b[k]]) for k in a}
        return self._with_vertices(out) if vertices else out

    def _with_vertices(self, out: dict) -> dict:
        out["vertices"] = self.pose_vertices(out)
        del out["_G"]
        return out

    @_one_blas
    def step(self, scan_points) -> dict:
        """One scan (N, 3) -> dict of (n, ...) arrays (the keys of SPEC 7 that vary per frame) for the n frames
        that became final: n = 1, except 0 for the first latency + rotation_lag scans; :meth:`finish` gives
        the rest."""
        return self._with_vertices(self.push([scan_points]))

    @_one_blas
    def run(self, scans, vertices: bool = True) -> dict:
        """A whole sequence (list of (N_t, 3) scans) in one call; equal to :meth:`step` per frame, then
        :meth:`finish`. With ``vertices=False`` the vertices are left to :meth:`pose_vertices` (e.g. in chunks)."""
        self.reset()
        out = [self.push(scans), self.finish(vertices=False)]
        out = {k: np.concatenate([o[k] for o in out]) for k in out[0]}
        return self._with_vertices(out) if vertices else out

    def static_outputs(self) -> dict:
        """The per-target outputs: rest_joints (22, 3) and weights (V, 22)."""
        return {"rest_joints": self.rest_joints.astype(np.float32), "weights": self.weights.astype(np.float32)}


__all__ = ["Retargeter", "InputError", "WEIGHTS_DIR", "leg_length", "column_ends"]
