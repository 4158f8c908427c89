"""A whole simulated study: the dataset and the simulation behind it (`Simulation`, saved as the generic
truth sidecar of `sim_scenes.truth`)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from sim_scenes.catalog import catalog, get_scene
from sim_scenes.dataset import Arrangement, Dataset, Participant, Placement, StudyInfo
from sim_scenes.schema import Scene
from sim_scenes.simulated.arrangements import DRAFTS_PER_SCENE, ideal_arrangement, noisy_arrangement
from sim_scenes.simulated.profiles import Profile, ProfileConfig, participant_rngs, sample_profile
from sim_scenes.simulated.rules import match_roles
from sim_scenes.truth import V1_LABELS, ParticipantTruth, StudyTruth, load_study_truth, save_study_truth


def external_id(index: int) -> str:
    return f"sim-{index + 1:04d}"


@dataclass
class Simulation:
    """The ground truth of a simulated study, stored apart from its dataset: each simulated
    participant's profile and their ideal arrangement of every catalogue scene (and every
    study scene), keyed by external id. `participant_ids` maps external ids to the ids the
    server gave (the dataset's `Participant.id`). Saved as the generic sidecar
    (`sim_scenes.truth`): the profile's categorical factors become its labels."""

    study: str
    seed: int
    config: ProfileConfig
    profiles: dict[str, Profile]
    ideals: dict[str, dict[str, list[Placement]]]
    participant_ids: dict[str, str] = field(default_factory=dict)
    scene_labels: dict[str, list[str]] = field(default_factory=dict)

    def ideal(self, external: str, scene_id: str) -> list[Placement]:
        return self.ideals[external][scene_id]

    def by_participant_id(self) -> dict[str, str]:
        """Dataset participant id -> external id."""
        return {pid: ext for ext, pid in self.participant_ids.items()}

    def study_truth(self) -> StudyTruth:
        people = [
            ParticipantTruth(
                participant_id=self.participant_ids.get(ext),
                external_id=ext,
                labels=profile_labels(profile),
                ideal=self.ideals[ext],
                profile=profile.to_json(),
            )
            for ext, profile in self.profiles.items()
        ]
        generator = {"name": "tidysim simulate", "seed": self.seed, "config": asdict(self.config)}
        return StudyTruth(study=self.study, generator=generator, scene_labels=self.scene_labels, participants=people)

    def to_json(self) -> dict[str, object]:
        return self.study_truth().model_dump(mode="json", exclude_none=True)

    @classmethod
    def from_study_truth(cls, sidecar: StudyTruth) -> Simulation:
        """Back from a sidecar this simulator wrote (it keeps each participant's profile)."""
        # each external id -> (the participant, its profile's fields)
        people = {p.external_id: (p, p.profile) for p in sidecar.participants if p.external_id and p.profile is not None}
        if len(people) != len(sidecar.participants):
            raise ValueError("not written by tidysim simulate: every participant needs an external_id and a profile")
        known = {f.name for f in fields(ProfileConfig)}
        settings: dict[str, Any] = sidecar.generator.get("config", {})
        values: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in settings.items() if k in known}
        config = ProfileConfig(**values)
        return cls(
            study=sidecar.study,
            seed=sidecar.generator.get("seed", 0),
            config=config,
            profiles={ext: Profile.from_json(profile) for ext, (_, profile) in people.items()},
            ideals={ext: dict(p.ideal) for ext, (p, _) in people.items()},
            participant_ids={ext: p.participant_id for ext, (p, _) in people.items() if p.participant_id},
            scene_labels=dict(sidecar.scene_labels),
        )


def profile_labels(profile: Profile) -> dict[str, str | bool]:
    """The profile's categorical factors, the sidecar's labels."""
    return {k: getattr(profile, k) for k in V1_LABELS}


def scene_labels(scene: Scene) -> list[str]:
    """The factors that shape a scene most: the line rule's grouping and direction for abstract
    scenes; handedness for real ones (the relational rules mirror with it), and size order too
    where the generic rows lay out every object."""
    if scene.kind == "abstract":
        return ["grouping", "line_axis"]
    return ["handedness"] if match_roles(scene) else ["handedness", "size_order"]


def save_truth(truth: Simulation, path: str | Path) -> None:
    save_study_truth(truth.study_truth(), path)


def load_truth(path: str | Path) -> Simulation:
    return Simulation.from_study_truth(load_study_truth(path))


def simulate_dataset(
    study_name: str,
    scene_ids: list[str],
    n: int,
    seed: int,
    config: ProfileConfig = ProfileConfig(),
    title: str = "",
    scenes: dict[str, Scene] | None = None,
) -> tuple[Dataset, Simulation]:
    """A simulated study of `n` participants ("sim-0001"...), each arranging `scene_ids` in
    order with their own noise, plus its Simulation. Deterministic in (seed, config, scenes).
    `scenes` gives scene definitions that take precedence over the catalogue's (e.g. the ones a
    server's study holds); participant ids equal external ids until a server
    assigns its own (see `server.simulate_commands`)."""
    given = dict(scenes or {})
    study_scenes = [given[s] if s in given else get_scene(s) for s in scene_ids]
    # ideals for the whole catalogue, with the study's own definitions of its scenes
    library = {**catalog(), **given, **{s.id: s for s in study_scenes}}
    participants, profiles, ideals = [], {}, {}
    for i in range(n):
        profile_rng, noise_rng = participant_rngs(seed, i)
        profile = sample_profile(profile_rng, config)
        ext = external_id(i)
        arrangements = [
            Arrangement(
                scene=scene.id,
                scene_version=scene.version,
                state="submitted",
                revision=DRAFTS_PER_SCENE + 1,
                placements=noisy_arrangement(profile, scene, noise_rng),
            )
            for scene in study_scenes
        ]
        participants.append(Participant(id=ext, external_id=ext, state="finished", simulated=True, arrangements=arrangements))
        profiles[ext] = profile
        ideals[ext] = {sid: ideal_arrangement(profile, scene) for sid, scene in sorted(library.items())}
    dataset = Dataset(
        study=StudyInfo(name=study_name, title=title, scenes=list(scene_ids)),
        scenes=study_scenes,
        participants=participants,
    )
    truth = Simulation(
        study=study_name,
        seed=seed,
        config=config,
        profiles=profiles,
        ideals=ideals,
        participant_ids={ext: ext for ext in profiles},
        scene_labels={sid: scene_labels(scene) for sid, scene in sorted(library.items())},
    )
    return dataset, truth
