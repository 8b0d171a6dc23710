"""The compilation cache folder: created private, refused where another user could write it
(the folder itself, or one above it), through the executors and the worker as well."""

import os
import stat

import pytest

from jaxdrift.storage.cache import (
    CacheDirError,
    check_cache_dir,
    default_cache_dir,
    secure_cache_dir,
)
from jaxdrift.sweep.executors import SchedulerError, make_executor

OTHER_UID = 4242  # we run as root in CI; as anyone else chown is not ours to do


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def _folder(tmp_path, name, mode):
    path = tmp_path / name
    path.mkdir()
    path.chmod(mode)
    return str(path)


@pytest.mark.parametrize("mode", [0o777, 0o770, 0o1777, 0o720])
def test_a_cache_others_can_write_is_refused_with_the_fix(tmp_path, mode):
    path = _folder(tmp_path, "xla", mode)
    with pytest.raises(CacheDirError, match=f"{path} is writable by other users") as err:
        check_cache_dir(path)
    assert f"chmod 700 {path}" in str(err.value)


@pytest.mark.parametrize("mode", [0o700, 0o755])
def test_a_cache_only_its_owner_can_write_is_accepted(tmp_path, mode):
    check_cache_dir(_folder(tmp_path, "xla", mode))


@pytest.mark.parametrize("mode", [0o1777, 0o755])
def test_a_private_cache_under_a_sticky_or_closed_folder_is_accepted(tmp_path, mode):
    shared = _folder(tmp_path, "shared", mode)
    os.mkdir(os.path.join(shared, "xla"), 0o700)
    check_cache_dir(os.path.join(shared, "xla"))


def test_a_private_cache_under_a_folder_others_can_write_is_refused(tmp_path):
    # Without the sticky bit, anyone may rename xla away and put their own in its place.
    shared = _folder(tmp_path, "shared", 0o777)
    os.mkdir(os.path.join(shared, "xla"), 0o700)
    with pytest.raises(CacheDirError, match=f"the folder {shared} above it .* rename"):
        check_cache_dir(os.path.join(shared, "xla"))


def test_a_link_to_an_unsafe_cache_is_refused(tmp_path):
    target = _folder(tmp_path, "open", 0o777)
    link = tmp_path / "xla"
    link.symlink_to(target)
    with pytest.raises(CacheDirError, match="writable by other users"):
        check_cache_dir(str(link))


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to give a folder away")
def test_a_cache_owned_by_someone_else_is_refused(tmp_path):
    path = _folder(tmp_path, "xla", 0o700)
    os.chown(path, OTHER_UID, -1)
    with pytest.raises(CacheDirError, match=f"belongs to uid {OTHER_UID}, not to this user"):
        check_cache_dir(path)
    parent = _folder(tmp_path, "theirs", 0o755)
    os.chown(parent, OTHER_UID, -1)
    os.mkdir(os.path.join(parent, "xla"), 0o700)
    with pytest.raises(CacheDirError, match=f"the folder {parent} above it"):
        check_cache_dir(os.path.join(parent, "xla"))


def test_the_default_cache_is_created_0700(tmp_path, monkeypatch):
    monkeypatch.delenv("JAXDRIFT_XLA_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "home" / ".cache"))
    old = os.umask(0o002)  # a umask that leaves folders group-writable must not matter
    try:
        path = default_cache_dir()
        assert path == str(tmp_path / "home" / ".cache" / "jaxdrift" / "xla")
        assert secure_cache_dir(path) == path
    finally:
        os.umask(old)
    for folder in (path, os.path.dirname(path), str(tmp_path / "home" / ".cache")):
        assert _mode(folder) == 0o700, folder
    assert _mode(tmp_path / "home") == 0o700
    secure_cache_dir(path)  # again: it exists, and is still fine


def test_executors_refuse_an_unsafe_cache_before_any_work(tmp_path):
    path = _folder(tmp_path, "xla", 0o777)
    for scheduler in ("serial", "processes", "local:1"):
        with pytest.raises(SchedulerError, match=f"chmod 700 {path}"):
            make_executor(scheduler, cache_dir=path)


def test_a_worker_refuses_an_unsafe_cache_too(tmp_path):
    # A cluster worker sees the cache on its own node: it checks before it loads anything.
    from jaxdrift.sweep.worker import enable_compilation_cache

    with pytest.raises(CacheDirError, match="writable by other users"):
        enable_compilation_cache(_folder(tmp_path, "xla", 0o777))
