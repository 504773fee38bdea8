"""Stage-wise training of SKR, SMRM and SKIN on the data of ``nets.dataset train``.

    python -m nets.train skr|smrm|skin|all --preset compact [--minutes M] [--steps N]

Adam, lr 1e-4, seeded. ``torchrun --nproc_per_node N -m nets.train ...`` trains data
parallel (gradients averaged over the processes, each drawing its own batches). Each stage logs losses to ``<out>/<stage>_log.csv``,
validates every ``--val-every`` steps, writes a resume checkpoint
(``<stage>_ckpt.pt``, tensors only, loaded with ``weights_only=True``) and the
weights as safetensors (``<stage>.safetensors``, config in the metadata).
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

from . import rotations as rot
from .bodies import cache_dir
from .config import PRESETS, to_dict
from .kinematics import forward_kinematics, linear_blend_skinning
from .skin import SKIN
from .skr import SKR
from .smrm import SMRM, Discriminator

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"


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
        while step < steps and time.time() - t0 < minutes * 60:
            self.train_mode(True)
            train_losses.append(self.train_step())
            step += 1
            bar.update(1)
            if step % val_every == 0 or step == steps:
                self.train_mode(False)
                with torch.no_grad():
                    val = self.validate()
                last = {"step": step, "train_loss": float(np.mean(train_losses)), "val_loss": val}
                w.writerow([step, round(time.time() - t0, 1), f"{last['train_loss']:.6g}", f"{val:.6g}"])
                if main_proc and val < best:   # keep the weights of the best validation so far
                    best = val
                    save_weights(self.model, self.out / f"{self.name}_best.safetensors", self.preset,
                                 {**last, **getattr(self, "last_val", {}), "best": "1"})
                log.flush()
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
    name = "skr"

    def __init__(self, preset, data, out, seed, batch=32):
        super().__init__(preset, data, out, seed)
        self.model = SKR(PRESETS[preset][0])
        self.opt = torch.optim.Adam(self.model.parameters(), lr=1e-4)
        self.batch = batch
        self.n = self.model.cfg.points

    tpose_fraction = 0.1   # share of T-pose clouds in a training batch: SKR also reads the target in T-pose

    def _sample(self, split, idx, augment):
        d = self.data[split]
        pts = torch.from_numpy(d["skr_points"][idx].astype(np.float32))
        j = torch.from_numpy(d["skr_joints"][idx])
        if pts.shape[1] > self.n:
            sel = torch.randperm(pts.shape[1], generator=self.g)[:self.n]
            pts = pts[:, sel]
        if augment and "skin_rest_points" in d:
            # replace some samples by T-pose bodies (the SKIN data holds their surface points)
            swap = (torch.rand(len(idx), generator=self.g) < self.tpose_fraction).nonzero().flatten()
            if len(swap):
                b = torch.randint(0, len(d["body_rest_joints"]), (len(swap),), generator=self.g).numpy()
                rest = torch.from_numpy(d["skin_rest_points"][b])
                sel = torch.randperm(rest.shape[1], generator=self.g)[:pts.shape[1]]
                if len(sel) == pts.shape[1]:
                    pts[swap] = rest[:, sel]
                    j[swap] = torch.from_numpy(d["body_rest_joints"][b])
        if augment:
            q = random_yaw(len(idx), self.g)[:, None]
            t = torch.randn(len(idx), 1, 3, generator=self.g) * torch.tensor([1.0, 1.0, 0.0])
            pts, j = rot.apply(q, pts) + t, rot.apply(q, j) + t
        return pts.to(self.device), j.to(self.device)

    def train_step(self):
        idx = np.sort(torch.randint(0, len(self.data["train"]["skr_joints"]), (self.batch,), generator=self.g).numpy())
        pts, j = self._sample("train", idx, True)
        loss = torch.nn.functional.mse_loss(self.model(pts), j)
        update(self.opt, loss)
        return loss.item()

    def validate(self):
        n = min(512, len(self.data["val"]["skr_joints"]))
        errs = []
        for s in range(0, n, 64):
            pts, j = self._sample("val", np.arange(s, min(n, s + 64)), False)
            errs.append((self.model(pts) - j).norm(dim=-1).mean().item())
        d = self.data["val"]
        if "skin_rest_points" in d:   # the validation bodies in T-pose
            rest = torch.from_numpy(d["skin_rest_points"][:, :self.n]).to(self.device)
            R = torch.from_numpy(d["body_rest_joints"]).to(self.device)
            self.last_val = {"val_mpjpe_m": float(np.mean(errs)),
                             "val_tpose_mpjpe_m": (self.model(rest) - R).norm(dim=-1).mean().item()}
        return float(np.mean(errs))   # MPJPE in metres


class SKINStage(Stage):
    name = "skin"

    def __init__(self, preset, data, out, seed, bodies=8, poses=4):
        super().__init__(preset, data, out, seed)
        self.model = SKIN(PRESETS[preset][2])
        self.opt = torch.optim.Adam(self.model.parameters(), lr=1e-4)
        self.nb, self.np_ = bodies, poses

    def _loss(self, split, b, p):
        d = self.data[split]
        rest = torch.from_numpy(d["skin_rest_points"][b])                  # (nb, P, 3)
        R = torch.from_numpy(d["body_rest_joints"][b])                      # (nb, 22, 3)
        q = torch.from_numpy(d["skin_rotations"][b[:, None], p])            # (nb, np, 22, 4)
        target = torch.from_numpy(d["skin_posed_points"][b[:, None], p])    # (nb, np, P, 3)
        rest, R, q, target = (x.to(self.device) for x in (rest, R, q, target))
        W = self.model(rest, R)                                             # (nb, P, 22)
        J, G = forward_kinematics(q, R[:, None, 0].expand(-1, q.shape[1], 3), R[:, None])
        posed = linear_blend_skinning(rest[:, None], W[:, None], G, J, R[:, None])
        return (posed - target).norm(dim=-1).mean()

    def train_step(self):
        d = self.data["train"]
        b = torch.randint(0, len(d["skin_rest_points"]), (self.nb,), generator=self.g).numpy()
        p = torch.randint(0, d["skin_rotations"].shape[1], (self.np_,), generator=self.g).numpy()
        loss = self._loss("train", b, p)
        update(self.opt, loss)
        return loss.item()

    def validate(self):
        d = self.data["val"]
        return self._loss("val", np.arange(len(d["skin_rest_points"])), np.arange(d["skin_rotations"].shape[1])).item()


class SMRMStage(Stage):
    name = "smrm"
    VAL_WINDOW = 60

    def __init__(self, preset, data, out, seed, batch=32, w_adv=1.0, w_rot=0.01, w_smooth=0.001, context=None):
        super().__init__(preset, data, out, seed)
        cfg = PRESETS[preset][1]
        if context:   # ablation of the context length (the paper's Table 3)
            import dataclasses
            cfg = dataclasses.replace(cfg, context=context)
        self.model, self.disc = SMRM(cfg), Discriminator(cfg)
        self.opt = torch.optim.Adam(self.model.parameters(), lr=1e-4)
        self.opt_d = torch.optim.Adam(self.disc.parameters(), lr=1e-4)
        self.batch, self.T = batch, cfg.context
        self.w = (w_adv, w_rot, w_smooth)
        self.scale = self._joint_scale()

    def _joint_scale(self) -> torch.Tensor:
        """Per-coordinate std (22, 3) of root-relative joints in pelvis heights over the training motions:
        the joint losses are measured in these units (as Villegas et al. normalise), so that the cycle
        term weighs as much as the adversarial one."""
        q, root, Ra, _ = self._windows("train", 64)
        h = Ra[:, 0, 2]
        J, _ = forward_kinematics(q, root * h[:, None, None], Ra[:, None])     # (n, T+1, 22, 3)
        rel = (J - J[:, :, :1]) / h[:, None, None, None]
        return rel.reshape(-1, 22, 3).std(0).clamp_min(0.02)

    def train_mode(self, on):
        self.model.train(on)
        self.disc.train(on)

    def _windows(self, split, n):
        d = self.data[split]
        starts = d["motion_clip_start"]
        lengths = np.diff(starts)
        ok = np.nonzero(lengths > self.T + 1)[0]
        c = ok[torch.randint(0, len(ok), (n,), generator=self.g).numpy()]
        off = (torch.rand(n, generator=self.g).numpy() * (lengths[c] - self.T - 1)).astype(int) + 1
        idx = starts[c][:, None] + off[:, None] + np.arange(-1, self.T)[None]   # one frame before the window
        q = torch.from_numpy(d["motion_rotations"][idx])
        root = torch.from_numpy(d["motion_root"][idx])
        nb = len(d["body_rest_joints"])
        a = torch.randint(0, nb, (n,), generator=self.g)
        b = (a + torch.randint(1, nb, (n,), generator=self.g)) % nb           # a different body
        R = torch.from_numpy(d["body_rest_joints"])
        return q.to(self.device), root.to(self.device), R[a].to(self.device), R[b].to(self.device)

    def _retarget(self, joints_src, prev_root_src, h_src, R_tgt):
        q, v, _ = self.model(joints_src, prev_root_src, h_src, R_tgt)
        h_tgt = R_tgt[:, 0, 2]
        s = h_tgt / h_src
        root = s[:, None, None] * joints_src[:, :, 0]      # the plain SPEC 5 rule
        J, _ = forward_kinematics(q, root, R_tgt[:, None])
        root_pred = (s[:, None] * prev_root_src)[:, None] + torch.cumsum(v * h_tgt[:, None, None], 1)
        return q, J, root_pred

    def _losses(self, split, n):
        q, root, Ra, Rb = self._windows(split, n)
        ha, hb = Ra[:, 0, 2], Rb[:, 0, 2]
        JA, _ = forward_kinematics(q, root * ha[:, None, None], Ra[:, None])   # (n, T+1, 22, 3)
        prev, JA = JA[:, 0, 0], JA[:, 1:]
        qA = q[:, 1:]
        qB, JB, rootB_pred = self._retarget(JA, prev, ha, Rb)
        qA2, JA2, _ = self._retarget(JB, prev * (hb / ha)[:, None], hb, Ra)
        l_cycle = (((JA2 - JA) / ha[:, None, None, None] / self.scale) ** 2).mean()
        # rotation cycle: squared geodesic angles summed over the 22 joints and the window's frames
        # (mean over windows); a mean over joints and frames weighs ~660x less and did not learn here
        l_rot = (rot.angle_between(qB, qA) ** 2).sum((1, 2)).mean() + (rot.angle_between(qA2, qA) ** 2).sum((1, 2)).mean()
        l_smooth = (((JB[:, 2:] - 2 * JB[:, 1:-1] + JB[:, :-2]) / hb[:, None, None, None] / self.scale) ** 2).mean()
        l_root = (rootB_pred - JB[:, :, 0]).norm(dim=-1).mean()
        return l_cycle, l_rot, l_smooth, l_root, JB, hb, JA, ha

    def train_step(self):
        l_cycle, l_rot, l_smooth, l_root, JB, hb, JA, ha = self._losses("train", self.batch)
        # discriminator: real = source motion, fake = retargeted motion (LSGAN)
        d_real, d_fake = self.disc(JA, ha), self.disc(JB.detach(), hb)
        l_d = ((d_real - 1) ** 2).mean() + (d_fake ** 2).mean()
        update(self.opt_d, l_d)
        l_adv = ((self.disc(JB, hb) - 1) ** 2).mean()
        w_adv, w_rot, w_smooth = self.w
        loss = l_cycle + w_adv * l_adv + w_rot * l_rot + w_smooth * l_smooth + l_root
        update(self.opt, loss)
        return loss.item()

    def validate(self):
        """MPJPE (m) of the retargeted joints against the ground truth (same rotations, SPEC 5 root)."""
        g = self.g.get_state()
        self.g.manual_seed(1234)
        T, self.T = self.T, self.VAL_WINDOW     # the same validation windows whatever the training context
        q, root, Ra, Rb = self._windows("val", 128)
        self.T = T
        self.g.set_state(g)
        ha, hb = Ra[:, 0, 2], Rb[:, 0, 2]
        JA, _ = forward_kinematics(q, root * ha[:, None, None], Ra[:, None])
        JB_gt, _ = forward_kinematics(q[:, 1:], root[:, 1:] * hb[:, None, None], Rb[:, None])
        qB, JB, rootB_pred = self._retarget(JA[:, 1:], JA[:, 0, 0], ha, Rb)
        self.last_val = {"val_mpjpe_m": (JB - JB_gt).norm(dim=-1).mean().item(),
                         "val_rot_geodesic_rad": rot.angle_between(qB, q[:, 1:]).mean().item(),
                         "val_root_predicted_m": (rootB_pred - JB_gt[:, :, 0]).norm(dim=-1).mean().item(),
                         "val_root_rule_m": (JB[:, :, 0] - JB_gt[:, :, 0]).norm(dim=-1).mean().item()}
        return self.last_val["val_mpjpe_m"]


STAGES = {"skr": SKRStage, "smrm": SMRMStage, "skin": SKINStage}


def load_data(folder: Path) -> dict:
    out = {}
    for split in ("train", "val"):
        f = folder / f"{split}.npz"
        if not f.exists():
            raise FileNotFoundError(f"{f} is missing: run `python -m nets.dataset train` first")
        with np.load(f, allow_pickle=False) as d:
            out[split] = {k: d[k] for k in d.files}
    return out


def count_parameters(preset: str) -> dict[str, int]:
    skr_cfg, smrm_cfg, skin_cfg = PRESETS[preset]
    mods = {"SKR": SKR(skr_cfg), "SMRM": SMRM(smrm_cfg), "SMRM discriminator": Discriminator(smrm_cfg),
            "SKIN": SKIN(skin_cfg)}
    return {k: sum(p.numel() for p in m.parameters()) for k, m in mods.items()}


BATCH = {"skr": ("skr_joints", 32), "smrm": ("motion_rotations", 32 * 30), "skin": ("skin_rest_points", 8)}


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


def ship(run: Path, dest: Path, data_dir: Path, eval_md: Path | None = None) -> str:
    """Copy a run's weights and loss logs to ``dest`` and write ``TRAINING.md`` from their metadata."""
    import platform
    import shutil
    from safetensors import safe_open
    dest.mkdir(parents=True, exist_ok=True)
    with np.load(data_dir / "train.npz", allow_pickle=False) as d:
        sizes = {k: d[k].shape for k in ("skr_points", "skr_joints", "motion_rotations", "body_rest_joints", "skin_rest_points",
                                         "skin_posed_points")}
    rows, preset = [], "?"
    for name in STAGES:
        f = run / f"{name}_best.safetensors"   # the best validation weights of the run
        if not f.exists():
            f = run / f"{name}.safetensors"
        if not f.exists():
            continue
        shutil.copy(f, dest / f"{name}.safetensors")
        if (run / f"{name}_log.csv").exists():
            shutil.copy(run / f"{name}_log.csv", dest / f"{name}_log.csv")
        with safe_open(str(f), framework="pt") as t:
            meta = t.metadata()
        preset = meta.get("preset", preset)
        key, per_step = BATCH[name]
        epochs = max(last_step(run / f"{name}_log.csv"), int(meta["step"])) * per_step / sizes[key][0]
        extra = {k: v for k, v in meta.items() if k.startswith("val_") and k != "val_loss"}
        minutes = _logged_minutes(run / f"{name}_log.csv") or float(meta["wall_s"]) / 60
        which = "best validation" if meta.get("best") else "last"
        trained = max(last_step(run / f"{name}_log.csv"), int(meta["step"]))
        rows.append(f"| {name.upper()}: step {int(meta['step']):,} ({which}) | {trained:,} | "
                    f"{epochs:.1f} | {minutes:.1f} | "
                    f"{float(meta['train_loss']):.4g} | {float(meta['val_loss']):.4g} | "
                    + ", ".join(f"{k} {float(v):.4g}" for k, v in extra.items()) + " |")
    import os
    text = [f"# Training record: preset `{preset}`\n",
            f"Machine: {platform.machine()} CPU, {os.cpu_count()} cores, no GPU; torch {torch.__version__}; "
            "Adam, lr 1e-4, seed 0; each stage one process with 1 thread, SKR and SMRM side by side.",
            f"Data (`python -m nets.dataset train`): {sizes['body_rest_joints'][0]} training bodies, "
            f"{sizes['motion_rotations'][0]:,} motion frames at 30 fps, {sizes['skr_points'][0]:,} SKR scans of "
            f"{sizes['skr_points'][1]} points, SKIN {sizes['skin_rest_points'][0]} bodies x "
            f"{sizes['skin_rest_points'][1]} points x {sizes['skin_posed_points'][1]} poses.\n",
            "Losses: SKR val = MPJPE (m) on validation scans; SMRM val = MPJPE (m) of the retargeted joints "
            "(ground-truth source joints, other bodies); SKIN val = mean vertex error (m) of LBS with the predicted "
            "weights. Train columns are the training objectives. Logs: the `*_log.csv` files here.\n",
            "| stage: shipped weights | steps trained | epochs | minutes | train loss there | val there | other validation figures there |",
            "|---|---:|---:|---:|---:|---:|---|", *rows]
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
        sp = argparse.ArgumentParser(prog="python -m nets.train ship")
        sp.add_argument("--run", type=Path, default=cache_dir() / "runs" / "compact")
        sp.add_argument("--dest", type=Path, default=WEIGHTS_DIR / "compact")
        sp.add_argument("--data", type=Path, default=cache_dir() / "train")
        sp.add_argument("--eval", type=Path, default=Path("docs/eval_compact.md"))
        b = sp.parse_args(argv[1:])
        print(ship(b.run, b.dest, b.data, b.eval))
        return
    ap = argparse.ArgumentParser(prog="python -m nets.train", description=__doc__.splitlines()[0])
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
    data = load_data(a.data or cache_dir() / "train")
    record = {"preset": a.preset, "parameters": counts}
    for name in (STAGES if a.stage == "all" else [a.stage]):
        device = a.device
        if device == "cuda" and int(os.environ.get("WORLD_SIZE", "1")) > 1:
            device = f"cuda:{os.environ.get('LOCAL_RANK', '0')}"
        extra = {"w_rot": a.w_rot, "context": a.context or None} if name == "smrm" else {}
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
