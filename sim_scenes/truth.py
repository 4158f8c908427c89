"""The ground-truth sidecar: what the generator of a study's participants knows and a dataset
does not (docs/dataset-format.md, "Ground-truth sidecar").

Per participant: an ideal (noise-free) arrangement per scene and named categorical labels (the
generator's factors, e.g. handedness). `tidysim simulate` writes one; any other generator can
write the same JSON. `tidysim evaluate` scores against the ideals ("error vs ideal") and
`tidysim train --plot-latent` colours the user space by the labels. Version 1 files (written by
earlier `tidysim simulate`, keyed by external id with the simulator's profile) are still read.
"""

from __future__ import annotations

import json
from functools import cached_property
from pathlib import Path
from typing import Any, Final, Literal

from pydantic import Field, StrictBool, StrictInt, StrictStr, ValidationError, model_validator

from sim_scenes.catalog import catalog
from sim_scenes.dataset import Dataset, Placement, read_text
from sim_scenes.schema import Strict

TRUTH_FORMAT: Final = "tidysim-truth"
TRUTH_VERSION: Final = 2
Label = StrictStr | StrictBool | StrictInt  # categorical values only: a float is no category


class ParticipantTruth(Strict):
    participant_id: str | None = Field(None, description="the dataset's participants[].id")
    external_id: str | None = Field(None, description="the dataset's participants[].external_id (used when ids differ)")
    labels: dict[str, Label] = Field(default_factory=dict, description="categorical factors, e.g. handedness: left")
    ideal: dict[str, list[Placement]] = Field(default_factory=dict, description="scene id -> noise-free arrangement")
    profile: dict[str, Any] | None = Field(None, description="generator-specific details; readers ignore it")

    @model_validator(mode="after")
    def _identified(self) -> ParticipantTruth:
        if not self.participant_id and not self.external_id:
            raise ValueError("a participant needs participant_id or external_id")
        for scene, placements in self.ideal.items():
            objects = [p.object for p in placements]
            if len(set(objects)) != len(objects):
                raise ValueError(f"ideal of scene {scene!r}: an object appears twice")
        return self


class StudyTruth(Strict):
    format: Literal["tidysim-truth"] = TRUTH_FORMAT
    version: Literal[2] = TRUTH_VERSION
    study: str
    generator: dict[str, Any] = Field(default_factory=dict, description="name, seed, settings: provenance only")
    scene_labels: dict[str, list[str]] = Field(
        default_factory=dict, description="scene id -> the labels that shape it most (figures, error breakdowns)"
    )
    participants: list[ParticipantTruth]

    @model_validator(mode="after")
    def _consistent(self) -> StudyTruth:
        for key in ("participant_id", "external_id"):
            ids = [getattr(p, key) for p in self.participants if getattr(p, key)]
            if len(set(ids)) != len(ids):
                raise ValueError(f"a {key} appears twice")
        names = {name for p in self.participants for name in p.labels}
        for scene, wanted in self.scene_labels.items():
            unknown = sorted(set(wanted) - names)
            if unknown:
                raise ValueError(f"scene_labels.{scene}: no participant has the labels {unknown}")
        return self

    @cached_property
    def _index(self) -> dict[tuple[str, str], ParticipantTruth]:
        index = {("id", p.participant_id): p for p in self.participants if p.participant_id}
        index.update({("external", p.external_id): p for p in self.participants if p.external_id})
        return index

    def find(self, participant_id: str, external_id: str | None = None) -> ParticipantTruth | None:
        """By the dataset's participant id, else by its external id (a dataset imported into a
        server gets new ids but keeps external ones)."""
        found = self._index.get(("id", participant_id))
        if found is None and external_id:
            found = self._index.get(("external", external_id))
        return found

    def key_labels(self, scene_id: str) -> list[str]:
        """The labels that shape this scene (scene_labels), else every label in the file."""
        if scene_id in self.scene_labels:
            return self.scene_labels[scene_id]
        return sorted({name for p in self.participants for name in p.labels})

    def problems(self, dataset: Dataset) -> list[str]:
        """What does not fit the dataset: ideals of objects its scenes lack; participants without truth."""
        scenes = {s.id: set(s.object_ids) for s in dataset.scenes}
        out = []
        missing = [p.id for p in dataset.participants if self.find(p.id, p.external_id) is None]
        if missing:
            out.append(f"{len(missing)} of {len(dataset.participants)} participants have no truth (e.g. {missing[0]})")
        for p in self.participants:
            for scene, placements in p.ideal.items():
                unknown = sorted({pl.object for pl in placements} - scenes.get(scene, {pl.object for pl in placements}))
                if unknown:
                    who = p.participant_id or p.external_id
                    out.append(f"participant {who}, ideal of {scene!r}: objects not in the scene: {', '.join(unknown)}")
        return out


def default_sidecar_path(data_path: Path) -> Path:
    """Where a dataset file's sidecar is looked for: next to it as <name>.truth.json."""
    return data_path.with_name(data_path.stem + ".truth.json")


def study_sidecar_path(data_dir: Path, study: str) -> Path:
    """Where `tidysim simulate` puts a study's sidecar when no dataset file is written."""
    return Path(data_dir) / "truth" / f"{study}.json"


# The simulator's profile fields that are categories (version 1 files carry only the profile).
V1_LABELS = ("handedness", "grouping", "line_axis", "size_order", "group_flip", "spacing", "sloppy")


def _from_v1(data: dict[str, Any]) -> StudyTruth:
    people = []
    for external, person in data["participants"].items():
        profile = person["profile"]
        people.append(
            ParticipantTruth(
                participant_id=person.get("participant_id"),
                external_id=external,
                profile=profile,
                labels={k: profile[k] for k in V1_LABELS if k in profile},
                ideal=person["ideal"],
            )
        )
    kinds = {s.id: s.kind for s in catalog().values()}
    scenes = {scene for person in data["participants"].values() for scene in person["ideal"]}
    scene_labels = {s: ["grouping", "line_axis"] if kinds[s] == "abstract" else ["handedness"] for s in scenes if s in kinds}
    generator = {"name": "tidysim simulate", "seed": data.get("seed"), "config": data.get("config", {})}
    return StudyTruth(study=data["study"], generator=generator, scene_labels=scene_labels, participants=people)


def parse_study_truth(data: Any, shown: str = "truth sidecar") -> StudyTruth:
    """Validate a decoded sidecar (version 2, or version 1 converted). ValueError names the problem."""
    if not isinstance(data, dict) or data.get("format") != TRUTH_FORMAT:
        raise ValueError(f"{shown}: not a {TRUTH_FORMAT} file (format must be {TRUTH_FORMAT!r})")
    try:
        if data.get("version") == 1:
            return _from_v1(data)
        return StudyTruth.model_validate(data)
    except ValidationError as exc:
        fields = "; ".join(f"{'.'.join(str(p) for p in e['loc']) or '(top level)'}: {e['msg']}" for e in exc.errors())
        raise ValueError(f"{shown}: {fields}") from None
    except (KeyError, TypeError) as exc:
        raise ValueError(f"{shown}: version 1 file without {exc}") from None


def load_study_truth(path: str | Path) -> StudyTruth:
    path = Path(path)
    try:
        data = json.loads(read_text(path))
    except FileNotFoundError:
        raise ValueError(f"{path}: no such file") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON: {exc}") from None
    return parse_study_truth(data, str(path))


def save_study_truth(sidecar: StudyTruth, path: str | Path) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(sidecar.model_dump(mode="json", exclude_none=True), indent=1, sort_keys=True) + "\n")
