"""Simulated participants: people with latent, ground-truth tidying preferences.

A `Profile` holds one simulated person's preferences. `ideal_arrangement` turns a profile and
any scene into the noise-free arrangement that person would call tidy (the ground truth the
experiments score against); `noisy_arrangement` adds that person's placement noise, which is
what they submit. `simulate_dataset` builds a whole study as a `Dataset` plus its `Simulation`
(profiles and ideals, saved as a truth sidecar), which is kept apart from the dataset because a real dataset has none.

The generative model, its distributions and what they imply for the experiments are described
in docs/simulated-participants.md; keep the two in step.

Coordinates as in `sim_scenes.schema`: metres, origin at the surface centre, +x right, +y away
from the participant. Layout rules work in "dominant-side" coordinates u = x * hand_sign
(+u is the dominant hand's side), so handedness mirrors everything the rules place.

One concern per module: `profiles` (who the people are), `footprints` (an object's footprint,
`settle`), `rules` (the dining and office rules), `rows` (the generic rows), `lines` (abstract
scenes), `arrangements` (ideal, noisy and draft arrangements), `scoring` (error and proxy rating),
`study` (a whole study and its `Simulation`). Every public name is importable from this package.
"""

from sim_scenes.simulated.arrangements import DRAFTS_PER_SCENE, draft_steps, ideal_arrangement, noisy_arrangement
from sim_scenes.simulated.footprints import MIN_CLEARANCE, MIN_EDGE_MARGIN, ROUND_SHAPES, half_extents, settle
from sim_scenes.simulated.lines import SHAPE_RANK, abstract_groups
from sim_scenes.simulated.profiles import Profile, ProfileConfig, sample_profile, sample_profiles
from sim_scenes.simulated.rows import HANDLED_WORDS, TALL
from sim_scenes.simulated.rules import DINING, OFFICE, RULE_SETS, Role, RuleSet, match_roles
from sim_scenes.simulated.scoring import PROXY_RATING_SCALE_CM, arrangement_error_cm, proxy_rating
from sim_scenes.simulated.study import (
    Simulation,
    external_id,
    load_truth,
    profile_labels,
    save_truth,
    scene_labels,
    simulate_dataset,
)

__all__ = [
    "DINING",
    "DRAFTS_PER_SCENE",
    "HANDLED_WORDS",
    "MIN_CLEARANCE",
    "MIN_EDGE_MARGIN",
    "OFFICE",
    "PROXY_RATING_SCALE_CM",
    "Profile",
    "ProfileConfig",
    "ROUND_SHAPES",
    "RULE_SETS",
    "Role",
    "RuleSet",
    "SHAPE_RANK",
    "TALL",
    "Simulation",
    "abstract_groups",
    "arrangement_error_cm",
    "draft_steps",
    "external_id",
    "half_extents",
    "ideal_arrangement",
    "load_truth",
    "match_roles",
    "noisy_arrangement",
    "profile_labels",
    "proxy_rating",
    "sample_profile",
    "sample_profiles",
    "save_truth",
    "scene_labels",
    "settle",
    "simulate_dataset",
]
