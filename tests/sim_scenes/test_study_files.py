"""Study files are read plain or gzip-compressed (results/ ships them as .json.gz), and a file that
is neither is refused by name, through the CLI as well."""

from __future__ import annotations

import gzip
from pathlib import Path

import pytest

from server.cli import main
from sim_scenes.dataset import load, save
from sim_scenes.simulated import save_truth, simulate_dataset
from sim_scenes.truth import load_study_truth


def gzipped(path: Path) -> Path:
    out = path.with_name(path.name + ".gz")
    out.write_bytes(gzip.compress(path.read_bytes()))
    return out


def test_a_gzip_compressed_dataset_and_truth_read_as_the_plain_files(tmp_path: Path) -> None:
    dataset, truth = simulate_dataset("gz", ["dining"], 3, seed=1)
    save(dataset, tmp_path / "gz.json")
    save_truth(truth, tmp_path / "gz.truth.json")
    assert load(gzipped(tmp_path / "gz.json")) == load(tmp_path / "gz.json")
    plain, packed = load_study_truth(tmp_path / "gz.truth.json"), load_study_truth(gzipped(tmp_path / "gz.truth.json"))
    assert packed == plain and packed.problems(dataset) == []


def test_a_file_that_is_neither_is_refused_by_name(tmp_path: Path, capsys) -> None:
    broken = tmp_path / "broken.json.gz"
    broken.write_bytes(b"\x1f\x8b" + b"not really gzip")
    with pytest.raises(ValueError, match="broken.json.gz: neither UTF-8 JSON nor gzip-compressed JSON"):
        load_study_truth(broken)
    latin = tmp_path / "latin.json"
    latin.write_bytes('{"caf\xe9": 1}'.encode("latin-1"))
    assert main(["evaluate", "--data", str(latin), "--truth", str(latin)]) == 2
    assert "latin.json: neither UTF-8 JSON nor gzip-compressed JSON" in capsys.readouterr().err
