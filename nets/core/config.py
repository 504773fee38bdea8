"""Frozen configs of the three networks and the two size presets (``paper``, ``compact``).

One source of truth for widths: the networks are rebuilt from the config stored
with their weights.
"""
from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class SKRConfig:
    conv1: int = 64
    conv2: int = 128
    conv3: int = 1024
    fc1: int = 512
    fc2: int = 256
    stn_widths: tuple = (64, 128, 1024, 512, 256)
    dropout: float = 0.3
    points: int = 2048
    head: str = "votes"        # "votes": point-anchored joints; "global": the paper's regression head
    vote_hidden: int = 256
    frame: str = "whole"       # the canonical heading: "whole" cloud or its shoulder "band" (nets.core.canonical);
                               # "whole" for weights saved before the field existed, "band" in the presets


@dataclasses.dataclass(frozen=True)
class SMRMConfig:
    hidden: int = 512
    layers: int = 2
    dropout: float = 0.2
    context: int = 30
    disc_hidden: int = 256
    joint_filter: tuple = (1.0, 0.0)   # causal alpha-beta filter on the source joints before SMRM (1, 0: none)


@dataclasses.dataclass(frozen=True)
class SKINConfig:
    hidden: int = 256
    dropout: float = 0.2


PRESETS = {
    "paper": (SKRConfig(frame="band"), SMRMConfig(), SKINConfig()),
    "compact": (SKRConfig(conv1=64, conv2=64, conv3=256, fc1=256, fc2=128, stn_widths=(32, 64, 128, 64, 32),
                          points=1024, vote_hidden=64, frame="band"),
                SMRMConfig(hidden=128, layers=2, disc_hidden=128),
                SKINConfig(hidden=128)),
}


def to_dict(cfg) -> dict:
    return dataclasses.asdict(cfg)


def from_dict(cls, d: dict):
    d = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
    return cls(**d)
