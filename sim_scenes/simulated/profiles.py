"""Simulated participants' latent preferences: the population's distribution (`ProfileConfig`),
one person's preferences (`Profile`) and seeded draws of them."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np


@dataclass(frozen=True)
class ProfileConfig:
    """The population's distribution of preferences (docs/simulated-participants.md)."""

    p_left_handed: float = 0.12
    p_group_by_colour: float = 0.5
    p_lines_along_x: float = 0.5
    p_ascending: float = 0.5
    p_group_flip: float = 0.5
    p_compact: float = 0.5
    compact_gap: tuple[float, float] = (0.01, 0.03)  # m, uniform
    spacious_gap: tuple[float, float] = (0.04, 0.07)  # m, uniform
    offset_sd: tuple[float, float] = (0.04, 0.02)  # m, normal sd of the personal (x, y) offset
    offset_limit: tuple[float, float] = (0.08, 0.04)  # m, the offset is clipped to +-limit
    noise_sigma: tuple[float, float] = (0.01, 0.03)  # m, uniform, placement noise sd per axis
    p_sloppy: float = 0.08
    sloppy_sigma: tuple[float, float] = (0.04, 0.07)  # m, uniform, a sloppy participant's noise sd
    yaw_sigma_per_metre: float = 2.5  # yaw noise sd (rad) = this * noise sigma: 0.025-0.075 rad


@dataclass(frozen=True)
class Profile:
    """One simulated participant's latent preferences (the ground truth)."""

    handedness: Literal["right", "left"]
    grouping: Literal["colour", "shape"]  # abstract scenes: what splits the two lines
    line_axis: Literal["x", "y"]  # abstract scenes: lines run left-right (x) or away from the person (y)
    size_order: Literal["ascending", "descending"]  # along a line / row: small first or large first
    group_flip: bool  # abstract scenes: swaps which group takes the first line
    spacing: Literal["compact", "spacious"]
    gap: float  # m, the gap this person leaves between neighbouring objects
    offset: tuple[float, float]  # m, where this person centres things relative to the surface centre
    noise_sigma: float  # m, sd of placement noise per axis
    sloppy: bool
    yaw_sigma: float  # rad

    @property
    def hand_sign(self) -> int:
        """+1 if the dominant side is +x (right-handed), -1 if it is -x."""
        return 1 if self.handedness == "right" else -1

    @property
    def edge_margin(self) -> float:
        """How far from the surface edges this person keeps things."""
        return 0.02 + self.gap

    def to_json(self) -> dict[str, object]:
        return asdict(self)

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Profile:
        """From `to_json`'s object as JSON gives it back (a sidecar's `profile`: values of any
        type, `offset` a list); the constructor rejects a missing or unknown field."""
        values = dict(data)
        values["offset"] = tuple(values["offset"])
        return cls(**values)


def sample_profile(rng: np.random.Generator, config: ProfileConfig = ProfileConfig()) -> Profile:
    """Draw one profile. Every factor is drawn independently, always in the same order."""
    left = rng.random() < config.p_left_handed
    colour = rng.random() < config.p_group_by_colour
    along_x = rng.random() < config.p_lines_along_x
    ascending = rng.random() < config.p_ascending
    flip = bool(rng.random() < config.p_group_flip)
    compact = rng.random() < config.p_compact
    gap = float(rng.uniform(*(config.compact_gap if compact else config.spacious_gap)))
    offset_x, offset_y = (
        float(np.clip(rng.normal(0.0, sd), -limit, limit)) for sd, limit in zip(config.offset_sd, config.offset_limit)
    )
    sloppy = rng.random() < config.p_sloppy
    sigma = float(rng.uniform(*(config.sloppy_sigma if sloppy else config.noise_sigma)))
    return Profile(
        handedness="left" if left else "right",
        grouping="colour" if colour else "shape",
        line_axis="x" if along_x else "y",
        size_order="ascending" if ascending else "descending",
        group_flip=flip,
        spacing="compact" if compact else "spacious",
        gap=gap,
        offset=(offset_x, offset_y),
        noise_sigma=sigma,
        sloppy=bool(sloppy),
        yaw_sigma=config.yaw_sigma_per_metre * sigma,
    )


def participant_rngs(seed: int, index: int) -> tuple[np.random.Generator, np.random.Generator]:
    """Independent streams for participant `index`'s profile and placement noise. Keyed by the
    index, so participant 7 is the same person whether 10 or 75 are simulated."""
    profile_seq, noise_seq = np.random.SeedSequence(seed, spawn_key=(index,)).spawn(2)
    return np.random.default_rng(profile_seq), np.random.default_rng(noise_seq)


def sample_profiles(n: int, seed: int, config: ProfileConfig = ProfileConfig()) -> list[Profile]:
    return [sample_profile(participant_rngs(seed, i)[0], config) for i in range(n)]
