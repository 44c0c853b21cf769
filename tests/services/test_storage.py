"""The server's storage of trial files (app.services.storage), in a local folder (file://)
and in fsspec's memory store (memory://): keys read back what was written, whole; a key
outside the root names no file in either; a local symlink out of the root is not
followed."""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from pathlib import Path

import fsspec
import pytest

from app.services import trial_files
from app.services.simulation import InfrastructureError, TrialFiles
from app.services.storage import Storage, checked_key
from app.settings import Settings

FILES = TrialFiles(trajectory_npz=b"arrays", trajectory_json=b"{}", replay_viser=b"replay")
OUTSIDE = ("../secret.txt", "sessions/../../secret.txt", "/secret.txt", "a//b", "./a", "a\\b")


@pytest.fixture(params=["file", "memory"])
def store(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Storage]:
    """A store whose root has a secret.txt beside it (outside it)."""
    if request.param == "file":
        (tmp_path / "secret.txt").write_bytes(b"not ours")
        yield Storage(f"file://{tmp_path / 'data'}")
        return
    memory, base = fsspec.filesystem("memory"), f"/test-{uuid.uuid4().hex}"
    memory.pipe_file(f"{base}/secret.txt", b"not ours")
    yield Storage(f"memory://{base}/data")
    memory.rm(base, recursive=True)


def test_a_written_key_reads_back_whole_and_a_missing_one_is_not_found(store: Storage) -> None:
    assert store.write("sessions/1/a.bin", b"ours") == "sessions/1/a.bin"
    assert store.read("sessions/1/a.bin") == b"ours"
    assert store.is_file("sessions/1/a.bin")
    assert not store.is_file("sessions/1")  # a folder is not a file
    assert not store.is_file("sessions/1/b.bin")
    with pytest.raises(FileNotFoundError):
        store.read("sessions/1/b.bin")
    store.write("sessions/1/a.bin", b"again")  # replaced whole
    assert store.read("sessions/1/a.bin") == b"again"


@pytest.mark.parametrize("key", [*OUTSIDE, "", None])
def test_a_key_outside_the_root_names_no_file_and_is_never_written(
    store: Storage, key: str | None
) -> None:
    assert checked_key(key) is None
    assert not store.is_file(key)
    with pytest.raises(FileNotFoundError):
        store.read(key)
    if key is not None:
        with pytest.raises(ValueError, match="not a relative POSIX path"):
            store.write(key, b"x")


def test_a_local_symlink_out_of_the_root_is_not_followed(tmp_path: Path) -> None:
    store = Storage.folder(tmp_path / "data")
    (tmp_path / "secret.txt").write_bytes(b"not ours")
    store.write("sessions/inside.viser", b"ours")
    assert store.local_root is not None
    (store.local_root / "sessions" / "out.viser").symlink_to(tmp_path / "secret.txt")
    (store.local_root / "sessions" / "in.viser").symlink_to(
        store.local_root / "sessions" / "inside.viser"
    )
    assert store.local_file("sessions/out.viser") is None
    with pytest.raises(FileNotFoundError):
        store.read("sessions/out.viser")
    assert store.read("sessions/in.viser") == b"ours"  # a link inside the root is fine


def test_only_a_folder_has_a_local_root(tmp_path: Path) -> None:
    assert Storage(f"file://{tmp_path / 'd'}").local_root == (tmp_path / "d").resolve()
    assert Storage("memory://x").local_root is None
    assert Storage("memory://x").local_file("a") is None


def test_a_data_folder_with_spaces_and_accents_is_the_root_itself(tmp_path: Path) -> None:
    """The default store is the data folder's own path (a file:// URL's %20 would be taken
    literally by fsspec and name another folder)."""
    folder = tmp_path / "Handover Lab" / "données #1"
    store = Storage(Settings(data_dir=folder).storage_location())
    assert store.local_root == folder.resolve()
    store.write("sessions/a.bin", b"ours")
    assert (folder / "sessions" / "a.bin").read_bytes() == b"ours"
    assert Storage.folder(folder).read("sessions/a.bin") == b"ours"


def test_a_local_folder_that_is_a_symlink_out_of_the_root_is_never_written(
    tmp_path: Path,
) -> None:
    store = Storage.folder(tmp_path / "data")
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "data" / "sessions").symlink_to(tmp_path / "elsewhere")
    with pytest.raises(OSError, match="outside the storage root"):
        store.write("sessions/1/a.bin", b"x")
    assert not any((tmp_path / "elsewhere").rglob("*.bin"))


def test_an_unknown_protocol_is_refused_naming_the_url() -> None:
    with pytest.raises(ValueError, match="nosuch://x"):
        Storage("nosuch://x")


def test_a_trials_files_land_under_its_key_folder(store: Storage) -> None:
    folder = trial_files.trial_dir(3, 12)
    assert folder == "sessions/3/trials/00012"
    npz, replay = trial_files.write_trial_files(store, folder, FILES)
    assert (npz, replay) == (f"{folder}/trajectory.npz", f"{folder}/replay.viser")
    assert (store.read(npz), store.read(replay)) == (b"arrays", b"replay")
    assert trial_files.read_trajectory(store, npz) == (b"arrays", b"{}")


def test_no_partial_file_stays_in_a_local_folder(tmp_path: Path) -> None:
    store = Storage.folder(tmp_path / "data")
    trial_files.write_trial_files(store, trial_files.trial_dir(1, 0), FILES)
    folder = tmp_path / "data" / "sessions" / "1" / "trials" / "00000"
    assert sorted(p.name for p in folder.iterdir()) == [
        "replay.viser",
        "trajectory.json",
        "trajectory.npz",
    ]


def test_a_folder_that_cannot_be_written_is_an_infrastructure_error(tmp_path: Path) -> None:
    store = Storage.folder(tmp_path / "data")
    (tmp_path / "data" / "sessions").write_text("a file where the folder should be")
    with pytest.raises(InfrastructureError, match="cannot write the trial's files"):
        trial_files.write_trial_files(store, trial_files.trial_dir(1, 0), FILES)
