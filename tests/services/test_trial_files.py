"""The files a worker sends back, written by the server: whole or not at all, under the
trial's folder, and a disk that refuses is an infrastructure error (the trial is retried)."""

from __future__ import annotations

from pathlib import Path

import pytest

from app.services import trial_files
from app.services.simulation import InfrastructureError, TrialFiles

FILES = TrialFiles(trajectory_npz=b"arrays", trajectory_json=b"{}", replay_viser=b"replay")


def test_a_trials_files_land_in_its_folder_and_no_partial_file_stays(tmp_path: Path) -> None:
    folder = trial_files.trial_dir(tmp_path, 3, 12)
    assert folder == tmp_path / "sessions" / "3" / "trials" / "00012"
    npz, replay = trial_files.write_trial_files(folder, FILES)
    assert (npz.read_bytes(), replay.read_bytes()) == (b"arrays", b"replay")
    assert (folder / "trajectory.json").read_bytes() == b"{}"
    assert trial_files.read_trajectory(npz) == (b"arrays", b"{}")
    assert sorted(p.name for p in folder.iterdir()) == [
        "replay.viser",
        "trajectory.json",
        "trajectory.npz",
    ]


def test_a_folder_that_cannot_be_written_is_an_infrastructure_error(tmp_path: Path) -> None:
    blocker = tmp_path / "sessions"
    blocker.write_text("a file where the folder should be")
    with pytest.raises(InfrastructureError, match="cannot write the trial's files"):
        trial_files.write_trial_files(trial_files.trial_dir(tmp_path, 1, 0), FILES)
