"""A NeatNet version's user space as data (the dashboard's Models page): every participant's
preference vector u in the plane (model/user_space.py), with the labels of the study's truth
sidecar when the study has one."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from sqlalchemy.orm import Session

from model.methods.neatnet_methods import NeatNetMethod
from model.user_space import label_panels, participant_labels, plane
from server import crud, datasets, model_registry
from server import models as m
from server.schemas import UserPoint, UserSpaceOut
from server.summaries import study_sidecar


def user_space_of(
    session: Session, study: m.Study, row: m.ModelVersion, loaded: model_registry.LoadedModels, data_dir: Path
) -> UserSpaceOut:
    """u of every participant with a submitted arrangement of the version's scenes, encoded from
    all of them in one forward pass."""
    from model.evaluation import participant_examples  # noqa: PLC0415 keeps torch out of the web app's start

    if row.method != "NeatNet":
        raise crud.InvalidInput(("path", "version"), f"version {row.version} is {row.method}: only NeatNet has a user space")
    method = loaded.get(row)
    assert isinstance(method, NeatNetMethod), method  # the version's file holds the method its row names
    trained = method.trained
    dataset = datasets.export_study(session, study.name, include_drafts=False)
    scenes = set(row.scenes)
    people = [p for p in dataset.participants if any(a.state == "submitted" and a.scene in scenes for a in p.arrangements)]
    ids = [p.id for p in people]
    u = trained.user_vectors([participant_examples(dataset, pid, row.scenes) for pid in ids]) if ids else None
    points: np.ndarray | list[tuple[float, float]]
    points, axes = plane(u) if u is not None else ([], ("u[0]", "u[1]"))
    truth = study_sidecar(data_dir, study.name)
    labels_of = participant_labels(truth, dataset, ids) if truth else {}
    names = label_panels(truth, labels_of, row.scenes) if truth else []
    training = set(trained.split.train) if trained.split else set()
    return UserSpaceOut(
        study=study.name,
        model_version=row.version,
        latent_dim=trained.model.config.latent_dim,
        axes=axes,
        labels=names,
        points=[
            UserPoint(
                participant_id=p.id,
                external_id=p.external_id,
                trained=p.id in training,
                x=float(x),
                y=float(y),
                labels={n: v for n, v in labels_of.get(p.id, {}).items() if n in names},
            )
            for p, (x, y) in zip(people, points)
        ],
    )
