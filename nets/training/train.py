"""Stage-wise training of SKR, SMRM and SKIN on data drawn on the fly (``nets.engine.pool``).

    python -m nets.training.train skr|smrm|skin|all --preset compact [--minutes M] [--steps N] [--lr LR]
    python -m nets.training.train ship          # the best weights + TRAINING.md into nets/weights/compact

Adam, the learning rate decaying exponentially to 1/20 over the budget, seeded.
``torchrun --nproc_per_node N -m nets.training.train ...`` trains data parallel
(gradients averaged over the processes, each drawing its own batches). Each
stage logs losses to ``<out>/<stage>_log.csv``, validates every
``--val-every`` steps, keeps the best validation weights
(``<stage>_best.safetensors``), writes a resume checkpoint (``<stage>_ckpt.pt``,
tensors only, loaded with ``weights_only=True``) and the last weights
(``<stage>.safetensors``, config in the metadata). ``make train`` runs the
shipped recipe.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from ..models import rotations as rot
from ..engine.bodies import cache_dir
from ..core.config import PRESETS, to_dict
from ..core.filters import LagSmoother
from ..core.skeleton import BONES
from ..models.kinematics import forward_kinematics, linear_blend_skinning
from ..models.skin import SKIN
from ..models.skr import SKR
from ..models.smrm import SMRM, Discriminator
from ..models.ik import analytic_rotations

WEIGHTS_DIR = Path(__file__).resolve().parent.parent / "weights"


def save_weights(model: torch.nn.Module, path: Path, preset: str, extra: dict | None = None) -> None:
    from safetensors.torch import save_file
    meta = {"config": json.dumps(to_dict(model.cfg)), "preset": preset, **{k: str(v) for k, v in (extra or {}).items()}}
    save_file({k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}, str(path), metadata=meta)


def _meta(path: Path) -> dict:
    from safetensors import safe_open
    with safe_open(str(path), framework="pt") as f:
        return f.metadata() or {}


def world() -> tuple[int, int]:
    """(rank, world size) under ``torchrun`` (data parallel), else (0, 1)."""
    import torch.distributed as dist
    return (dist.get_rank(), dist.get_world_size()) if dist.is_available() and dist.is_initialized() else (0, 1)


def update(opt: torch.optim.Optimizer, loss: torch.Tensor) -> None:
    """One optimiser step; under torchrun the gradients are averaged over the processes first."""
    opt.zero_grad()
    loss.backward()
    rank, size = world()
    if size > 1:
        import torch.distributed as dist
        for group in opt.param_groups:
            for p in group["params"]:
                if p.grad is not None:
                    dist.all_reduce(p.grad)
                    p.grad /= size
    opt.step()


def random_yaw(n: int, g: torch.Generator) -> torch.Tensor:
    a = torch.rand(n, generator=g) * 2 * np.pi
    return rot.from_axis_angle(torch.tensor([0.0, 0, 1]).expand(n, 3), a)


class Stage:
    """Shared loop: steps with a time/step budget, CSV log, validation, checkpoints."""
    name = ""

    device = torch.device("cpu")

    def __init__(self, preset, data, out, seed):
        self.preset, self.data, self.out = preset, data, out
        rank, _ = world()
        self.g = torch.Generator().manual_seed(seed + 1000 * rank)   # each process its own batches
        torch.manual_seed(seed)                                       # the same initial weights everywhere

    def to(self, device) -> "Stage":
        self.device = torch.device(device)
        self.model.to(self.device)
        if hasattr(self, "disc"):
            self.disc.to(self.device)
            self.scale = self.scale.to(self.device)
        return self

    def run(self, steps: int, minutes: float, val_every: int, resume: bool = True) -> dict:
        ckpt = self.out / f"{self.name}_ckpt.pt"
        step = 0
        if resume and ckpt.exists():
            state = torch.load(ckpt, weights_only=True, map_location=self.device)
            if "model" in state:
                self.load_state(state)
            else:   # early checkpoints held the model only, as flat "model.*" keys
                self.model.load_state_dict({k[6:]: v for k, v in state.items() if k.startswith("model.")})
            step = int(state["step"])
        main_proc = world()[0] == 0
        log = open(self.out / f"{self.name}_log.csv" if main_proc else os.devnull, "a", newline="")
        w = csv.writer(log)
        if step == 0:
            w.writerow(["step", "time_s", "train_loss", "val_loss"])
        t0, last = time.time(), {}
        best_file = self.out / f"{self.name}_best.safetensors"
        best = float(_meta(best_file).get("val_loss", "inf")) if resume and best_file.exists() else float("inf")
        bar = tqdm(total=steps, initial=step, desc=f"train {self.name}", disable=not main_proc)
        train_losses = []

        def check(row: dict) -> float:
            """Validate, log the row (step, train_loss) and keep the weights of the best validation so far."""
            nonlocal best
            self.train_mode(False)
            with torch.no_grad():
                val = self.validate()
            loss = "" if row.get("train_loss") is None else f"{row['train_loss']:.6g}"
            w.writerow([row["step"], round(time.time() - t0, 1) if row["step"] else 0.0, loss, f"{val:.6g}"])
            if main_proc and val < best:
                best = val
                save_weights(self.model, best_file, self.preset,
                             {**row, "val_loss": val, **getattr(self, "last_val", {}), "best": "1"})
            log.flush()
            return val

        if step == 0 and self.init and main_proc:   # the weights it starts from, scored as every check is
            check({"step": 0})
        lr0 = [grp["lr"] for opt in self.optimizers() for grp in opt.param_groups]
        while step < steps and time.time() - t0 < minutes * 60:
            # learning rate decays exponentially to 1/20 over the budget (steps or minutes, whichever binds)
            frac = min(1.0, max(step / steps, (time.time() - t0 + self.resumed_s) / (minutes * 60 + self.resumed_s)))
            for grp, lr in zip((grp for opt in self.optimizers() for grp in opt.param_groups), lr0):
                grp["lr"] = lr * 0.05 ** frac
            self.train_mode(True)
            train_losses.append(self.train_step())
            step += 1
            bar.update(1)
            if step % val_every == 0 or step == steps:
                last = {"step": step, "train_loss": float(np.mean(train_losses))}
                last["val_loss"] = val = check(last)
                bar.set_postfix(train=f"{last['train_loss']:.4g}", val=f"{val:.4g}")
                train_losses = []
                if main_proc:
                    torch.save({**self.state(), "step": torch.tensor(step)}, ckpt)
        bar.close()
        self.train_mode(False)
        with torch.no_grad():
            last.setdefault("val_loss", self.validate())
        last.update(step=step, wall_s=round(time.time() - t0, 1))
        if main_proc:
            torch.save({**self.state(), "step": torch.tensor(step)}, ckpt)
            save_weights(self.model, self.out / f"{self.name}.safetensors", self.preset,
                         {**last, **getattr(self, "last_val", {})})
        log.close()
        return last

    resumed_s = 0.0
    init = None        # the weights a stage starts from (--init), validated before the first step

    def optimizers(self):
        return [self.opt] + ([self.opt_d] if hasattr(self, "opt_d") else [])

    def state(self) -> dict:
        """Resume state: tensors, numbers and dicts only (loads with ``weights_only=True``)."""
        s = {"model": self.model.state_dict(), "opt": self.opt.state_dict()}
        if hasattr(self, "disc"):
            s.update(disc=self.disc.state_dict(), opt_d=self.opt_d.state_dict())
        return s

    def load_state(self, s: dict) -> None:
        self.model.load_state_dict(s["model"])
        self.opt.load_state_dict(s["opt"])
        if hasattr(self, "disc") and "disc" in s:
            self.disc.load_state_dict(s["disc"])
            self.opt_d.load_state_dict(s["opt_d"])

    def train_mode(self, on):
        self.model.train(on)


class SKRStage(Stage):
    """SKR on fresh scans of the pool (``nets.pool.Pool.skr_batch``); loss: mean joint distance (m), and with
    ``w_dense`` > 0 the dense vote supervision (:func:`dense_vote_loss`)."""
    name = "skr"

    def __init__(self, preset, data, out, seed, batch=32, head=None, partial=0.3, scan_noise=0.008,
                 w_dense=0.0, points_range=None, init=None, frame=None, size_weight=0.0, bend=0.0, tilt=0.0, **_):
        super().__init__(preset, data, out, seed)
        self.partial, self.scan_noise, self.w_dense, self.size_weight = partial, scan_noise, w_dense, size_weight
        self.bend, self.tilt = bend, tilt
        import dataclasses
        cfg = PRESETS[preset][0]
        cfg = dataclasses.replace(cfg, **{k: v for k, v in (("head", head), ("frame", frame)) if v})
        self.model = SKR(cfg)
        self.init = init
        if init:
            from safetensors.torch import load_file
            self.model.load_state_dict(load_file(str(init)))
        self.opt = torch.optim.Adam(self.model.parameters(), lr=1e-4)
        self.batch = batch
        self.n = self.model.cfg.points
        # point count per batch, log-uniform in this range (default: 1/2 to 1 of the network's)
        self.points_range = tuple(points_range) if points_range else (self.n // 2, self.n)
        gv = torch.Generator(device=data["val"].device).manual_seed(4321)
        self.val = [data["val"].skr_batch(64, self.n, gv) for _ in range(6)]
        self.val_t = data["val"].skr_batch(64, self.n, gv, tpose=1.0, partial=0.0, noise=0.0)
        # the validation at the runtime's reading (nets/weights/<preset>/runtime.json: 512 points)
        self.val_512 = [data["val"].skr_batch(64, 512, gv) for _ in range(6)]

    def train_step(self):
        lo, hi = self.points_range
        n = int(round(lo * (hi / lo) ** torch.rand(1, generator=self.g).item()))
        pts, j = self.data["train"].skr_batch(self.batch, n, self.g, partial=self.partial, noise=self.scan_noise,
                                              bend=self.bend, tilt=self.tilt)
        pts, j = pts.to(self.device), j.to(self.device)
        wb = size_weights(j, self.size_weight)[:, None]
        if self.w_dense > 0:
            pred, frame, x, w, off = self.model.votes(pts)
            loss = ((pred - j).norm(dim=-1) * wb).mean() + self.w_dense * dense_vote_loss(pts, j, frame, x, w, off)
        else:
            loss = ((self.model(pts) - j).norm(dim=-1) * wb).mean()
        update(self.opt, loss)
        return loss.item()

    def validate(self):
        errs = [(self.model(p) - j).norm(dim=-1).mean().item() for p, j in self.val]
        p, j = self.val_t
        e = (self.model(p) - j).norm(dim=-1)
        self.last_val = {"val_mpjpe_m": float(np.mean(errs)), "val_tpose_mpjpe_m": e.mean().item(),
                         "val_tpose_worst_joint_m": e.mean(0).max().item(),
                         "val_512_mpjpe_m": float(np.mean([(self.model(p) - j).norm(dim=-1).mean().item()
                                                           for p, j in self.val_512]))}
        # the weights kept are the best at both readings: the preset's point count and the runtime's 512
        return 0.5 * (self.last_val["val_mpjpe_m"] + self.last_val["val_512_mpjpe_m"])


def size_weights(joints: torch.Tensor, power: float) -> torch.Tensor:
    """Per-scan loss weights (n,) from the true joints (n, 22, 3): the body's size (the sum of its 21 bone
    lengths, which no pose changes) to the power -power, scaled to mean 1. 0: every scan alike (errors in
    metres); 1: errors in units of the body's size (a toddler's 3 cm counts as much as a 4-times-larger
    adult's 12)."""
    size = torch.stack([(joints[:, c] - joints[:, p]).norm(dim=-1) for c, p in BONES], -1).sum(-1)
    w = (size / size.mean()) ** -power
    return w / w.mean()


def dense_vote_loss(pts, joints, frame, x, w, off, sigma=0.08, w_vote=1.0):
    """Dense supervision of SKR's vote head, as voting regressors train theirs: for each joint, a target
    distribution over the points, ``softmax(-d^2 / (2 (sigma s)^2))`` of their distances d to the true joint
    (s the cloud's RMS radius, so about 3.5 cm on an adult), which the predicted weights must match
    (cross-entropy), and each point's vote (point + offset) pulled onto the true joint in proportion to its
    target weight (metres). Without it only the weighted mean is asked for, and a mean between both legs
    is a cheap answer for a knee (seen on striding validation scans)."""
    from ..models.skr import from_canonical
    B, N, J = w.shape
    d2 = (pts[:, :, None] - joints[:, None]).pow(2).sum(-1)                  # (B, N, 22)
    t = torch.softmax(-d2 / (2 * (sigma * frame[1]) ** 2), dim=1)
    ce = -(t * torch.log(w.clamp_min(1e-12))).sum(1).mean()
    votes = from_canonical((x[:, :, None] + off).reshape(B, N * J, 3), *frame).view(B, N, J, 3)
    vote = (t * (votes - joints[:, None]).norm(dim=-1)).sum(1).mean()
    return 0.01 * ce + w_vote * vote


def alpha_beta(x: torch.Tensor, alpha: float, beta: float) -> torch.Tensor:
    """The runtime's causal alpha-beta filter (``nets.core.filters.RootFilter``) along dim 1 of (n, T, ...)."""
    if alpha >= 1:
        return x
    out = [x[:, 0]]
    s, v = x[:, 0], torch.zeros_like(x[:, 0])
    for t in range(1, x.shape[1]):
        pred = s + v
        r = x[:, t] - pred
        s, v = pred + alpha * r, v + beta * r
        out.append(s)
    return torch.stack(out, 1)


def smooth_rotations(q: torch.Tensor, taps: torch.Tensor) -> torch.Tensor:
    """The runtime's rotation smoother (``nets.core.filters.LagSmoother`` on sign-continuous quaternions, then
    normalised) along dim 1 of q (n, T, ..., 4), differentiably, on the frames whose whole window is in:
    (n, T - 2 lag, ..., 4) for frames lag .. T - 1 - lag, ``taps`` (2 lag + 1,) being the smoother's inner
    coefficients. Each neighbour takes the sign of its frame's own quaternion, which for a window of a few
    frames is the runtime's frame-to-frame continuity."""
    k = len(taps)
    lag = (k - 1) // 2
    T = q.shape[1]
    mid = q[:, lag:T - lag]
    out = torch.zeros_like(mid)
    for j in range(k):
        nb = q[:, j:T - k + 1 + j]
        sign = torch.where((nb * mid).sum(-1, keepdim=True) < 0, -1.0, 1.0).to(q.dtype)
        out = out + taps[j] * sign * nb
    return out / out.norm(dim=-1, keepdim=True).clamp_min(1e-9)


def perturb_skeleton(R: torch.Tensor, g: torch.Generator, sigma: float) -> torch.Tensor:
    """Rest joints with the errors of a predicted skeleton: per-joint noise of up to ``sigma`` (m, scaled by
    the pelvis height over 0.95 m) and a small global offset."""
    n = R.shape[0]
    s = sigma * torch.rand(n, 1, 1, generator=g, device=R.device) * R[:, :1, 2:3] / 0.95
    return R + torch.randn(R.shape, generator=g, device=R.device) * s + \
        torch.randn(n, 1, 3, generator=g, device=R.device) * s


class SKINStage(Stage):
    """SKIN on pool bodies: LBS vertex error (m) on posed points plus cross-entropy to the true weights,
    read through perturbed skeletons (up to 2 cm) so that it tolerates the skeleton SKR gives."""
    name = "skin"
    W_CE = 0.02

    def __init__(self, preset, data, out, seed, bodies=8, poses=4, points=2048, **_):
        super().__init__(preset, data, out, seed)
        self.model = SKIN(PRESETS[preset][2])
        self.opt = torch.optim.Adam(self.model.parameters(), lr=1e-4)
        self.nb, self.np_, self.P = bodies, poses, points
        gv = torch.Generator(device=data["val"].device).manual_seed(99)
        self.val = [data["val"].skin_batch(8, points, 4, gv) for _ in range(2)]
        self.gv_state = gv.get_state()

    def _loss(self, batch, g):
        P, Wt, R, q, posed = (x.to(self.device) for x in batch)
        Rn = perturb_skeleton(R, g, 0.02)
        logits = self.model.logits(P, Rn)
        W = torch.softmax(logits, -1)
        J, G = forward_kinematics(q, R[:, None, 0].expand(-1, q.shape[1], 3), R[:, None])
        pred = linear_blend_skinning(P[:, None], W[:, None], G, J, R[:, None])
        lbs = (pred - posed).norm(dim=-1).mean()
        ce = -(Wt * torch.log_softmax(logits, -1)).sum(-1).mean()
        return lbs, ce

    def train_step(self):
        lbs, ce = self._loss(self.data["train"].skin_batch(self.nb, self.P, self.np_, self.g), self.g)
        loss = lbs + self.W_CE * ce
        update(self.opt, loss)
        return loss.item()

    def validate(self):
        g = torch.Generator(device=self.device).manual_seed(7)
        lbs = [self._loss(b, g)[0].item() for b in self.val]
        self.last_val = {"val_lbs_m": float(np.mean(lbs))}
        return float(np.mean(lbs))


class SMRMStage(Stage):
    """SMRM on windows of the training clips, source and target bodies from the pool.

    ``losses="paired"``: the data engine's ground truth (the source's local rotations are the target's,
    SPEC 5): geodesic rotation error + FK joint error on the target + smoothing. ``losses="paper"``:
    the paper's unsupervised recipe (cycle, adversarial, rotation cycle, smoothing). The source joints
    carry the noise of a predicted skeleton (``noise`` m per joint and frame, plus a per-window bias) and
    the target's rest joints that of SKR, so that the model learns to read SKR's output.
    """
    name = "smrm"
    VAL_WINDOW = 60

    def __init__(self, preset, data, out, seed, batch=32, w_adv=1.0, w_rot=0.01, w_smooth=0.001, context=None,
                 losses="paired", noise=0.015, skr_windows=None, init=None, joint_filter=None, latency=0,
                 w_acc=0.0, w_geodesic=1.0, rotation_smoother=None, **_):
        super().__init__(preset, data, out, seed)
        self.w_acc, self.w_geodesic = w_acc, w_geodesic
        cfg = PRESETS[preset][1]
        if context:   # the context length (the paper's Table 3)
            import dataclasses
            cfg = dataclasses.replace(cfg, context=context)
        if joint_filter:
            import dataclasses
            cfg = dataclasses.replace(cfg, joint_filter=tuple(joint_filter))
        self.model, self.disc = SMRM(cfg), Discriminator(cfg)
        self.opt = torch.optim.Adam(self.model.parameters(), lr=1e-4)
        self.opt_d = torch.optim.Adam(self.disc.parameters(), lr=1e-4)
        self.batch, self.T = batch, cfg.context
        self.w = (w_adv, w_rot, w_smooth)
        self.losses, self.noise = losses, noise
        if losses not in ("paired", "paper"):
            raise ValueError(f"losses must be 'paired' or 'paper', got {losses!r}")
        if w_geodesic < 0 or (losses == "paper" and w_geodesic != 1):
            raise ValueError(f"w_geodesic weights the paired loss's rotation geodesic: a number from 0, with "
                             f"losses 'paired' (got {w_geodesic} with losses {losses!r})")
        self.scale = torch.full((22, 3), 0.1)
        self.filt = cfg.joint_filter
        # the runtime's fixed-lag smoothing of the source joints (nets.core.filters.LagSmoother), applied to
        # every training window as the runtime does with this latency (0: none), at the default width (the
        # shipped SMRM was fine-tuned so; runtime.json's latency_width, chosen later, is narrower)
        self.smoother = LagSmoother(latency) if latency else None
        # the runtime's rotation smoother after SMRM (runtime.json's rotation_lag and rotation_width): with it,
        # the paired losses and the SKR-window validation score the rotations as the runtime gives them out
        self.rot_taps = None
        if rotation_smoother:
            lag, width = float(rotation_smoother[0]), float(rotation_smoother[1])
            if lag != int(lag) or lag < 1 or losses != "paired" or self.T <= 2 * lag + 2:
                raise ValueError("rotation_smoother (LAG, WIDTH) needs a whole number of frames of lag, at least 1, "
                                 "windows longer than 2 LAG + 2 frames (the frames with their whole window in, for "
                                 f"the acceleration) and the paired losses (got {rotation_smoother} with losses "
                                 f"{losses!r} and windows of {self.T} frames)")
            self.rot_lag = int(lag)
            taps = LagSmoother(self.rot_lag, degree=1, width=width).coefficients(self.rot_lag, self.rot_lag)
            self.rot_taps = torch.tensor(taps, dtype=torch.float32)
        self.skr_windows = None
        if skr_windows:   # windows whose source joints a trained SKR read (nets.training.skr_windows)
            with np.load(skr_windows, allow_pickle=False) as d:
                self.skr_windows = {k: torch.from_numpy(d[k]) for k in d.files}
            # windows read as SMRM reads them at run time (skr_windows --as-smrm-reads) are smoothed already
            smoothed = bool(self.skr_windows.pop("smoothed", torch.tensor(False)).item())
            self.skr_windows.pop("margin", None)
            self.skr_windows.pop("stride", None)
            for k in ("source_skr", "val_source_skr"):
                if k in self.skr_windows and not smoothed:
                    self.skr_windows[k] = self._smooth(self.skr_windows[k])
        self.init = init
        if init:
            from safetensors.torch import load_file
            self.model.load_state_dict(load_file(str(init)))

    def train_mode(self, on):
        self.model.train(on)
        self.disc.train(on)

    def _smooth(self, J: torch.Tensor) -> torch.Tensor:
        """(n, T, ...) windows smoothed along time as the runtime's latency does (each window on its own)."""
        if self.smoother is None:
            return J
        x = J.detach().cpu().numpy().swapaxes(0, 1)                       # (T, n, ...)
        return torch.from_numpy(self.smoother.run(x).swapaxes(0, 1).copy()).to(J.device)

    def _noisy(self, J, g, sigma):
        n = J.shape[0]
        s = sigma * torch.rand(n, 1, 1, 1, generator=g, device=J.device)
        return J + torch.randn(J.shape, generator=g, device=J.device) * s + \
            torch.randn(n, 1, 22, 3, generator=g, device=J.device) * s * 0.5

    def _skr_batch(self, pool, n, g, prefix=""):
        """A batch of SKR-read windows (the same tuple as :meth:`_batch`), source joints filtered as online."""
        w = self.skr_windows
        i = torch.randint(0, len(w[prefix + "a"]), (n,), generator=g)
        q, root, a, b = (w[prefix + k][i] for k in ("rotations", "root", "a", "b"))
        Ra, Rb = pool.R[a], pool.R[b]
        ha, hb = Ra[:, 0, 2], Rb[:, 0, 2]
        JA, _ = forward_kinematics(q, root * ha[:, None, None], Ra[:, None])
        JB, _ = forward_kinematics(q[:, 1:], root[:, 1:] * hb[:, None, None], Rb[:, None])
        JAn = alpha_beta(w[prefix + "source_skr"][i], *self.filt)      # smoothed once, at loading
        return q[:, 1:], JAn, ha, Rb, w[prefix + "rest_skr"][i], hb, JB, JA[:, 1:], Ra

    def _batch(self, pool, n, T, g, sigma):
        q, root, a, b = pool.windows(n, T, g)
        Ra, Rb = pool.R[a], pool.R[b]
        ha, hb = Ra[:, 0, 2], Rb[:, 0, 2]
        JA, _ = forward_kinematics(q, root * ha[:, None, None], Ra[:, None])     # (n, T+1, 22, 3)
        JB, _ = forward_kinematics(q[:, 1:], root[:, 1:] * hb[:, None, None], Rb[:, None])
        JAn = alpha_beta(self._smooth(self._noisy(JA, g, sigma)), *self.filt) if sigma > 0 else JA
        Rbn = perturb_skeleton(Rb, g, 0.015) if sigma > 0 else Rb
        return q[:, 1:], JAn, ha, Rb, Rbn, hb, JB, JA[:, 1:], Ra

    def _given_out(self, q, J, R_tgt):
        """SMRM's rotations q (n, T, 22, 4) and their joints J on R_tgt as the runtime's rotation smoother gives
        them out: the frames whose whole window is in (n, T - 2 lag, ...), J posed again from its own roots."""
        q = smooth_rotations(q, self.rot_taps.to(q.device))
        return q, forward_kinematics(q, J[:, self.rot_lag:-self.rot_lag, 0], R_tgt[:, None])[0]

    def _retarget(self, JA, ha, R_tgt):
        """JA (n, T+1, 22, 3) source joints with the frame before -> q, joints on R_tgt (SPEC 5 root), root_pred."""
        q, v, _ = self.model(JA[:, 1:], JA[:, 0], ha, R_tgt)
        h_tgt = R_tgt[:, 0, 2]
        s = h_tgt / ha
        root = s[:, None, None] * JA[:, 1:, 0]
        J, _ = forward_kinematics(q, root, R_tgt[:, None])
        root_pred = (s[:, None] * JA[:, 0, 0])[:, None] + torch.cumsum(v * h_tgt[:, None, None], 1)
        return q, J, root_pred

    def train_step(self):
        if self.skr_windows is not None and torch.rand(1, generator=self.g).item() < 0.5:
            q_gt, JAn, ha, Rb, Rbn, hb, JB_gt, JA, Ra = self._skr_batch(self.data["train"], self.batch, self.g)
        else:
            q_gt, JAn, ha, Rb, Rbn, hb, JB_gt, JA, Ra = self._batch(self.data["train"], self.batch, self.T,
                                                                    self.g, self.noise)
        qB, JB, rootB = self._retarget(JAn, ha, Rbn)
        if self.rot_taps is not None:      # the frames as the runtime's rotation smoother gives them out
            qB, JB = self._given_out(qB, JB, Rbn)
            q_gt, JB_gt = q_gt[:, self.rot_lag:-self.rot_lag], JB_gt[:, self.rot_lag:-self.rot_lag]
        w_adv, w_rot, w_smooth = self.w
        l_smooth = (((JB[:, 2:] - 2 * JB[:, 1:-1] + JB[:, :-2]) / hb[:, None, None, None] / self.scale) ** 2).mean()
        if self.losses == "paired":
            JB_true, _ = forward_kinematics(qB, JB_gt[:, :, 0], Rb[:, None])   # predicted rotations, true skeleton
            l_rot = rot.angle_between(qB, q_gt).mean()
            l_pos = ((JB_true - JB_gt).norm(dim=-1) / hb[:, None, None]).mean()
            loss = self.w_geodesic * l_rot + 10 * l_pos + w_smooth * l_smooth
            if self.w_acc:   # the acceleration error of SPEC 8 (joints of the predicted rotations, true root)
                acc = lambda x: x[:, 2:] - 2 * x[:, 1:-1] + x[:, :-2]
                loss = loss + self.w_acc * ((acc(JB_true) - acc(JB_gt)).norm(dim=-1) / hb[:, None, None]).mean()
            update(self.opt, loss)
            return loss.item()
        # the paper's recipe: cycle back onto the source body, adversarial, rotation cycle, smoothing
        prev_b = torch.cat([JB[:, :1], JB], 1)
        qA2, JA2, _ = self._retarget(prev_b, hb, Ra)
        l_cycle = (((JA2 - JA) / ha[:, None, None, None] / self.scale) ** 2).mean()
        l_rot = (rot.angle_between(qB, qA2.detach()) ** 2).sum((1, 2)).mean()
        d_real, d_fake = self.disc(JA, ha), self.disc(JB.detach(), hb)
        l_d = ((d_real - 1) ** 2).mean() + (d_fake ** 2).mean()
        update(self.opt_d, l_d)
        l_adv = ((self.disc(JB, hb) - 1) ** 2).mean()
        l_root = (rootB - JB[:, :, 0]).norm(dim=-1).mean()
        loss = l_cycle + w_adv * l_adv + w_rot * l_rot + w_smooth * l_smooth + l_root
        update(self.opt, loss)
        return loss.item()

    def validate(self):
        """MPJPE (m) of the retargeted joints against the ground truth (same rotations, SPEC 5 root),
        from the true source joints; the same on noisy joints and for the analytic rule."""
        g = torch.Generator(device=self.device).manual_seed(1234)
        gn = torch.Generator(device=self.device).manual_seed(1234)
        q_gt, JA, ha, Rb, _, hb, JB_gt, _, _ = self._batch(self.data["val"], 128, self.VAL_WINDOW, g, 0.0)
        qB, JB, _ = self._retarget(JA, ha, Rb)
        qa = analytic_rotations(JA[:, 1:], Rb[:, None])
        Ja, _ = forward_kinematics(qa, JB[:, :, 0], Rb[:, None])
        _, JAn, _, _, Rbn, _, _, _, _ = self._batch(self.data["val"], 128, self.VAL_WINDOW, gn, self.noise)
        _, JBn, _ = self._retarget(JAn, ha, Rbn)
        qan = analytic_rotations(JAn[:, 1:], Rbn[:, None])
        Jan, _ = forward_kinematics(qan, JBn[:, :, 0], Rbn[:, None])
        extra = {}
        if self.skr_windows is not None:   # on SKR's own readings of validation bodies and clips
            q_s, JAs, ha_s, Rb_s, Rbn_s, hb_s, JB_s, _, _ = self._skr_batch(self.data["val"], 256, g, "val_")
            qBs, JBs, _ = self._retarget(JAs, ha_s, Rbn_s)
            if self.rot_taps is not None:
                _, JBs = self._given_out(qBs, JBs, Rbn_s)
                JB_s = JB_s[:, self.rot_lag:-self.rot_lag]
            acc = lambda x: x[:, 2:] - 2 * x[:, 1:-1] + x[:, :-2]
            extra = {"val_skr_mpjpe_m": (JBs - JB_s).norm(dim=-1).mean().item(),
                     "val_skr_acc_m": (acc(JBs) - acc(JB_s)).norm(dim=-1).mean().item()}
            extra["val_skr_score"] = extra["val_skr_mpjpe_m"] + 10 * extra["val_skr_acc_m"]
        self.last_val = {**extra, "val_mpjpe_m": (JB - JB_gt).norm(dim=-1).mean().item(),
                         "val_rot_geodesic_rad": rot.angle_between(qB, q_gt).mean().item(),
                         "val_analytic_mpjpe_m": (Ja - JB_gt).norm(dim=-1).mean().item(),
                         "val_analytic_rot_rad": rot.angle_between(qa, q_gt).mean().item(),
                         "val_noisy_mpjpe_m": (JBn - JB_gt).norm(dim=-1).mean().item(),
                         "val_noisy_analytic_mpjpe_m": (Jan - JB_gt).norm(dim=-1).mean().item()}
        return self.last_val.get("val_skr_score", self.last_val["val_mpjpe_m"])


STAGES = {"skr": SKRStage, "smrm": SMRMStage, "skin": SKINStage}


def load_data(folder: Path | None = None, bodies: int = 384, device: str = "cpu", corners: bool = False) -> dict:
    """The pools of the training and validation splits (bodies built once and cached)."""
    from ..engine.dataset import concat_motions, motions
    from ..engine.pool import Pool, build_pool
    return {"train": Pool(build_pool(bodies, 0, corners=corners), concat_motions(motions("train")), device),
            "val": Pool(build_pool(16, 1000), concat_motions(motions("val")), device)}


def count_parameters(preset: str) -> dict[str, int]:
    skr_cfg, smrm_cfg, skin_cfg = PRESETS[preset]
    mods = {"SKR": SKR(skr_cfg), "SMRM": SMRM(smrm_cfg), "SMRM discriminator": Discriminator(smrm_cfg),
            "SKIN": SKIN(skin_cfg)}
    return {k: sum(p.numel() for p in m.parameters()) for k, m in mods.items()}


SAMPLES = {"skr": ("scans", 32), "smrm": ("windows of 60 frames", 32), "skin": ("bodies x 2048 points x 4 poses", 8)}
COMMANDS = {
    "skr": "python -m nets.training.train skr --minutes 62 --lr 1e-3 --threads 1 --val-every 500 --steps 200000, "
           "then resumed with --minutes 45 --lr 3e-4 and stopped after 30 minutes (the best weights kept)",
    "skin": "python -m nets.training.train skin --minutes 10 --lr 1e-3 --threads 1 --val-every 500",
    "smrm": "python -m nets.training.train smrm --minutes 32 --lr 1e-3 --context 60 --threads 1 --val-every 500; "
            "then python -m nets.training.skr_windows --skr <that SKR> --windows 300 --context 60 and "
            "python -m nets.training.train smrm --minutes 15 --lr 3e-4 --context 60 --skr-windows "
            "cache/skr_windows.npz --init <the first SMRM> --joint-filter 0.4 0.1 --out cache/runs/compact_ft",
}


def last_step(log: Path, default: int = 0) -> int:
    rows = [r for r in csv.reader(open(log)) if r and r[0] != "step"] if log.exists() else []
    return int(rows[-1][0]) if rows else default


def _logged_minutes(log: Path) -> float:
    """Training time over all (resumed) segments of a loss log: its clock restarts with each segment."""
    if not log.exists():
        return 0.0
    total, last = 0.0, 0.0
    for row in list(csv.reader(open(log)))[1:]:
        if row[0] == "step":
            continue
        t = float(row[1])
        if t < last:
            total += last
        last = t
    return (total + last) / 60


def ship(runs: dict[str, list[Path]], dest: Path, eval_md: Path | None = None) -> str:
    """Copy the best weights of each stage's (last) run to ``dest`` with the loss logs of all its runs, and
    write ``TRAINING.md`` from their metadata. ``runs``: stage -> runs in training order."""
    import platform
    import shutil
    from ..runtime.point_refine import FIRST, SECOND
    dest.mkdir(parents=True, exist_ok=True)
    rows, total, per_stage = [], 0.0, {}
    for name, folders in runs.items():
        run = folders[-1]
        f = run / f"{name}_best.safetensors"
        if not f.exists():
            f = run / f"{name}.safetensors"
        shutil.copy(f, dest / f"{name}.safetensors")
        for refiner, module in ((dest / "rest_refiner.npz", "rest_refiner"), (dest / "source_refiner.npz", "source_refiner"),
                                (dest / FIRST, "point_refiner"), (dest / SECOND, "point_refiner --stage 2")):
            if name != "skr" or not refiner.exists():
                continue
            from ..runtime.rest_refine import skr_key
            with np.load(refiner, allow_pickle=False) as d:
                stale = "skr" not in d.files or str(d["skr"]) != skr_key(dest / "skr.safetensors")
            if stale:       # fitted for the SKR shipped before: the runtime would refuse it
                refiner.unlink()
                print(f"removed {refiner} (fitted for other SKR weights): python -m nets.training.{module} "
                      f"--weights {dest} --write fits it again")
        meta = _meta(f)
        minutes, steps = 0.0, 0
        for i, r in enumerate(folders):
            log = r / f"{name}_log.csv"
            if log.exists():
                shutil.copy(log, dest / (f"{name}_log.csv" if len(folders) == 1 else f"{name}_log_{i + 1}.csv"))
                minutes += _logged_minutes(log)
                steps += last_step(log)
        total += minutes
        per_stage[name] = minutes
        what, per = SAMPLES[name]
        extra = ", ".join(f"{k} {float(v):.4g}" for k, v in meta.items() if k.startswith("val_") and k != "val_loss")
        rows.append(f"| {name.upper()} | {steps:,} | {steps * per:,} {what} | {minutes:.0f} | "
                    f"step {int(meta['step']):,} of the last run | {float(meta['val_loss']):.4g} | {extra} |")
    text = [f"# Training record: preset `compact`\n",
            f"Machine: {platform.machine()} CPU, {os.cpu_count()} cores, no GPU; torch {torch.__version__}; "
            "Adam with the learning rate decaying exponentially to 1/20 over each run's budget, seed 0; one thread "
            "per stage, SKR on one core and SKIN then SMRM (and the SKR-read windows, about 6 minutes) on the "
            f"other, side by side: {total:.0f} process-minutes in all, about "
            f"{max(per_stage.get('skr', 0), total - per_stage.get('skr', 0)):.0f} minutes of the 2-core machine "
            "(the longer of the two sides), while other work shared it.",
            "Data: drawn on the fly from a pool of 384 Anny bodies over the whole phenotype space (ages 0-1; "
            "boxes of +-0.08 around the six named test bodies held out) and the 131 training clips (CMU subjects "
            "01, 02, 05, 06, 16, 29; 42,094 frames at 30 fps); validation: 16 other bodies, clips of subjects 03 "
            "and 08 (`nets.engine.pool`).\n",
            "Validation: SKR = MPJPE (m) of fresh validation scans; SKIN = LBS vertex error (m) through "
            "perturbed skeletons; SMRM = MPJPE (m) of the retargeted joints from exact source joints, and, for "
            "the fine-tuned run, MPJPE + 10 Acc on windows read by SKR (`val_skr_*`).\n",
            "| stage | steps | samples drawn | minutes | shipped weights | val there | other validation figures there |",
            "|---|---:|---:|---:|---|---:|---|", *rows, "", "Commands:\n",
            *[f"- {k.upper()}: `{v}`" for k, v in COMMANDS.items() if k in runs]]
    if eval_md and Path(eval_md).exists():
        text += ["", Path(eval_md).read_text()]
    out = "\n".join(text) + "\n"
    (dest / "TRAINING.md").write_text(out)
    return out


def main(argv=None) -> None:
    if argv is None:
        import sys
        argv = sys.argv[1:]
    if argv and argv[0] == "ship":
        sp = argparse.ArgumentParser(prog="python -m nets.training.train ship")
        runs = cache_dir() / "runs"
        sp.add_argument("--skr", type=Path, nargs="+", default=[runs / "compact"])
        sp.add_argument("--skin", type=Path, nargs="+", default=[runs / "compact"])
        sp.add_argument("--smrm", type=Path, nargs="+", default=[runs / "compact", runs / "compact_ft"])
        sp.add_argument("--dest", type=Path, default=WEIGHTS_DIR / "compact")
        sp.add_argument("--eval", type=Path, default=Path("docs/eval_compact.md"))
        b = sp.parse_args(argv[1:])
        print(ship({"skr": b.skr, "skin": b.skin, "smrm": b.smrm}, b.dest, b.eval))
        return
    ap = argparse.ArgumentParser(prog="python -m nets.training.train", description=__doc__.splitlines()[0])
    ap.add_argument("stage", choices=[*STAGES, "all"])
    ap.add_argument("--preset", choices=list(PRESETS), default="compact")
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--minutes", type=float, default=20.0, help="wall-clock budget per stage")
    ap.add_argument("--val-every", type=int, default=200)
    ap.add_argument("--data", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-resume", action="store_true")
    ap.add_argument("--lr", type=float, default=1e-4, help="Adam learning rate (the paper's 1e-4)")
    ap.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's default)")
    ap.add_argument("--device", default="cpu", help="cpu, cuda, or cuda:LOCAL_RANK under torchrun")
    ap.add_argument("--w-rot", type=float, default=0.01, help="SMRM: weight of L_rot (0: the paper's Table 2 ablation)")
    ap.add_argument("--context", type=int, default=0, help="SMRM: training window length (0: the preset's 30)")
    ap.add_argument("--losses", choices=["paired", "paper"], default="paired",
                    help="SMRM: paired ground truth of the data engine, or the paper's unsupervised recipe")
    ap.add_argument("--noise", type=float, default=0.015, help="SMRM: joint noise of a predicted skeleton (m)")
    ap.add_argument("--w-acc", type=float, default=0.0, help="SMRM (paired): weight of the acceleration error "
                    "of the joints (SPEC 8's Acc, in source pelvis heights)")
    ap.add_argument("--w-geodesic", type=float, default=1.0, help="SMRM (paired): weight of the rotation "
                    "geodesic against the true local rotations (the joint positions' term has weight 10)")
    ap.add_argument("--latency", type=int, default=0, help="SMRM: the runtime latency (frames) whose fixed-lag "
                    "smoothing the source joints of every window get")
    ap.add_argument("--rotation-smoother", type=float, nargs=2, default=None, metavar=("LAG", "WIDTH"),
                    help="SMRM (paired): the paired losses and the validation score on SKR windows (the "
                         "score that picks the best weights with --skr-windows) through the runtime's rotation "
                         "smoother (runtime.json's rotation_lag and rotation_width), on the frames whose whole "
                         "window is in; the validation on exact joints stays on the raw rotations")
    ap.add_argument("--corners", action="store_true", help="training bodies from the arcsine law over the "
                    "phenotype space (more of them near its extremes, nets.engine.pool.sample_phenotypes)")
    ap.add_argument("--partial", type=float, default=0.3, help="SKR: fraction of training scans that are partial views")
    ap.add_argument("--scan-noise", type=float, default=0.008, help="SKR: largest sensor noise of training scans (m)")
    ap.add_argument("--head", choices=["votes", "global"], default=None, help="SKR head (default: the preset's)")
    ap.add_argument("--bodies", type=int, default=384, help="training bodies in the pool")
    ap.add_argument("--skr-windows", type=Path, default=None, help="SMRM: windows read by a trained SKR "
                    "(nets.training.skr_windows), half of each batch")
    ap.add_argument("--joint-filter", type=float, nargs=2, default=None, metavar=("ALPHA", "BETA"),
                    help="SMRM: the causal filter on the source joints (stored in its config, used online)")
    ap.add_argument("--init", type=Path, default=None, help="SMRM, SKR: start from these weights (.safetensors)")
    ap.add_argument("--frame", choices=["whole", "band"], default=None,
                    help="SKR: the canonical heading (default: the preset's; nets.core.canonical)")
    ap.add_argument("--size-weight", type=float, default=0.0,
                    help="SKR: weight each scan's joint error by its body's size (sum of bone lengths) to this "
                         "negative power (0: metres; 1: in units of the body's size; the dense vote loss is not "
                         "weighted)")
    ap.add_argument("--w-dense", type=float, default=0.0, help="SKR: weight of the dense vote supervision "
                    "(0: the joint loss alone)")
    ap.add_argument("--bend", type=float, default=0.0, help="SKR: share of posed training scans with the legs "
                    "bent more (0 to 60 degrees at the knee, nets.engine.pool.bend_legs)")
    ap.add_argument("--tilt", type=float, default=0.0, help="SKR: share of posed training scans with the whole body "
                    "turned 0 to 180 degrees about a horizontal axis (upside down at the most)")
    ap.add_argument("--points-range", type=int, nargs=2, default=None, metavar=("LO", "HI"),
                    help="SKR: training scans' point counts, log-uniform (default: 1/2 to 1 of the preset's)")
    a = ap.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    if int(os.environ.get("WORLD_SIZE", "1")) > 1:       # started by torchrun: data parallel
        import torch.distributed as dist
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    counts = count_parameters(a.preset)
    for k, v in counts.items():
        print(f"{a.preset} {k}: {v:,} parameters")
    out = a.out or cache_dir() / "runs" / a.preset
    out.mkdir(parents=True, exist_ok=True)
    data = load_data(None, a.bodies, corners=a.corners)
    record = {"preset": a.preset, "parameters": counts}
    for name in (STAGES if a.stage == "all" else [a.stage]):
        device = a.device
        if device == "cuda" and int(os.environ.get("WORLD_SIZE", "1")) > 1:
            device = f"cuda:{os.environ.get('LOCAL_RANK', '0')}"
        extra = {"w_rot": a.w_rot, "context": a.context or None, "losses": a.losses, "noise": a.noise,
                 "head": a.head, "skr_windows": a.skr_windows, "init": a.init,
                 "joint_filter": a.joint_filter, "partial": a.partial, "scan_noise": a.scan_noise,
                 "latency": a.latency, "w_acc": a.w_acc, "w_geodesic": a.w_geodesic, "rotation_smoother": a.rotation_smoother, "w_dense": a.w_dense, "points_range": a.points_range,
                 "frame": a.frame, "size_weight": a.size_weight, "bend": a.bend,
                 "tilt": a.tilt}
        stage = STAGES[name](a.preset, data, out, a.seed, **extra).to(device)
        for opt in (stage.opt, getattr(stage, "opt_d", None)):
            for group in (opt.param_groups if opt else []):
                group["lr"] = a.lr
        res = stage.run(a.steps, a.minutes, a.val_every, resume=not a.no_resume)
        res.update(getattr(stage, "last_val", {}))
        record[name] = res
        print(name, res)
    if world()[0] == 0:
        (out / "record.json").write_text(json.dumps(record, indent=1, default=str))
    print(f"weights and logs in {out}")


if __name__ == "__main__":
    main()
