"""The persistent XLA compilation cache, and the permissions that make it safe to share.

The cache holds compiled executables that every worker loads and runs. Whoever can write
into it -- or rename it, or a folder above it, and put their own in its place -- can run
code as each of those workers. So before a process reads or writes the cache, the folder is
created private (mode 0700) if it is missing, and refused if another user could change it:

- the cache folder must belong to this user and be writable by no one else (the sticky bit
  does not help here: it stops others deleting our entries, not adding their own under the
  names we will look up next);
- each folder above it must belong to this user or to root and be writable by no one else,
  unless it has the sticky bit (``/tmp``), which keeps others from renaming what is ours.

The same rule guards what else the engine reads back or writes into: the bound cache
(:mod:`jaxdrift.bound.cache`), the measured step costs (``step_cost.json``, a file:
:func:`check_cache_file`) and every output folder (:func:`check_output_folder`), where
another user could otherwise link a file the engine writes to one of yours.
"""

from __future__ import annotations

import os
import stat

CACHE_ENV = "JAXDRIFT_XLA_CACHE"


class CacheDirError(ValueError):
    """A compilation cache folder that other users could write; the message says the fix."""


def default_cache_dir() -> str | None:
    """The persistent XLA cache shared by all workers of this user (``JAXDRIFT_XLA_CACHE``
    overrides; ``off`` disables). On a cluster, point it at storage every node sees."""
    env = os.environ.get(CACHE_ENV)
    if env:
        return None if env.lower() == "off" else env
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "jaxdrift", "xla")


def _others_can_write(mode: int) -> bool:
    return bool(mode & (stat.S_IWGRP | stat.S_IWOTH))


HARM = {"compilation cache": "run code in every worker through it"}
# What another user could do with an output folder they can change (a study's, a run's).
OUTPUT_HARM = "replace what the engine writes there or plant files it reads back as results"


def _folders_above(*paths: str) -> list[str]:
    """Every folder above each of ``paths`` (absolute), the root first."""
    parents = set()
    for start in paths:
        head = os.path.dirname(start)
        while True:
            parents.add(head)
            if head == os.path.dirname(head):
                break
            head = os.path.dirname(head)
    return sorted(parents, key=len)


def _check(
    path: str,
    label: str,
    harm: str,
    own_hint: str,
    chmod_hint: str,
    move_hint: str,
    kind: str = "folder",
) -> None:
    """The one rule for what the engine trusts on disk (see the module's docstring).

    ``path`` (a folder, or a regular file for ``kind="file"``) must belong to this user and
    be writable by no one else; each folder above it, as given and as it resolves, must
    belong to this user or root and be writable by no one else unless it has the sticky
    bit. ``label`` starts each message; the hints say how to fix it.
    """
    uid = os.geteuid()
    st = os.stat(os.path.realpath(path))
    if not (stat.S_ISDIR if kind == "folder" else stat.S_ISREG)(st.st_mode):
        raise CacheDirError(f"{label}: not a {'folder' if kind == 'folder' else 'plain file'}")
    if st.st_uid != uid:
        raise CacheDirError(
            f"{label} belongs to uid {st.st_uid}, not to this user (uid {uid}), who could "
            f"{harm}; {own_hint}"
        )
    if _others_can_write(st.st_mode):
        raise CacheDirError(
            f"{label} is writable by other users (mode {stat.S_IMODE(st.st_mode):04o}), who "
            f"could {harm}; {chmod_hint}"
        )
    check_above(path, label, move_hint, kind)


def check_above(path: str, label: str, move_hint: str, kind: str = "folder") -> None:
    """Raise :class:`CacheDirError` (its message starting with ``label``) where a folder
    above ``path`` -- as given, and as it resolves -- belongs to neither this user nor root,
    or others can write it without the sticky bit: they could rename ``path`` away and put
    their own in its place. ``path`` need not exist (a file about to be written), nor the
    folders above it that are still to be made (they are made inside the ones checked)."""
    uid = os.geteuid()
    for parent in _folders_above(os.path.abspath(path), os.path.realpath(path)):
        try:
            pst = os.stat(parent)
        except FileNotFoundError:
            continue
        if pst.st_uid not in (uid, 0) or (
            _others_can_write(pst.st_mode) and not pst.st_mode & stat.S_ISVTX
        ):
            raise CacheDirError(
                f"{label}: the folder {parent} above it (uid {pst.st_uid}, "
                f"mode {stat.S_IMODE(pst.st_mode):04o}) lets another user rename "
                f"{'it' if kind == 'folder' else 'the file'} and put their own in its place; "
                f"run `chmod o-w,g-w {parent}` (or `chmod +t {parent}`), or {move_hint}"
            )


def check_cache_dir(path: str, what: str = "compilation cache", env: str = CACHE_ENV) -> None:
    """Raise :class:`CacheDirError` unless only this user (and root) can change ``path``.

    Both the path as given and the folder it resolves to are checked, so a symbolic link
    neither hides an unsafe target nor sits in a folder where others could replace it.
    ``what`` and ``env`` name the cache and the variable that moves it, in the message.
    """
    label = f"{what} {path}"
    harm = HARM.get(what, "plant entries that are read back as results")
    _check(
        path,
        label,
        harm,
        own_hint=f"use a folder of your own (set {env}=DIR, or {env}=off to run without the cache)",
        chmod_hint=f"run `chmod 700 {path}` (and empty it if you do not trust what is "
        f"there), or choose another folder with {env}=DIR",
        move_hint=f"choose another folder with {env}=DIR",
    )


def check_cache_file(path: str, what: str, env: str) -> None:
    """Raise :class:`CacheDirError` unless only this user (and root) can change the file
    ``path``: the cache folders' rule for a single file (``step_cost.json``), read back as
    a measurement. ``what`` and ``env`` name it and the variable that moves it."""
    label = f"{what} {path}"
    _check(
        path,
        label,
        "plant figures that are read back as measurements",
        own_hint=f"delete it (it is written again) or set {env}=FILE or {env}=off",
        chmod_hint=f"run `chmod go-w {path}` (or delete it: it is written again), or set "
        f"{env}=FILE",
        move_hint=f"set {env}=FILE or {env}=off",
        kind="file",
    )


def check_output_folder(path, option: str = "output", label: str | None = None) -> None:
    """Raise :class:`CacheDirError` unless only this user (and root) can change the output
    folder ``path``, and every folder above it as the caches' rule says: another user who
    can write there could link a file the engine writes to one of yours, or replace the
    chunks a resumed study reads back. ``option`` names the setting in the message, which
    starts with ``label`` (default: the option and the path). A folder not made yet has
    only the folders above it checked, so a refused one is not made."""
    label = label or f"{option} {str(path)!r}"
    move = f"choose another {option}"
    if not os.path.exists(path):  # only what is above it, before it is made there
        check_above(str(path), label, move)
        return
    _check(
        str(path),
        label,
        OUTPUT_HARM,
        own_hint=f"use a folder of your own ({move})",
        chmod_hint=f"run `chmod go-w {path}`, or {move}",
        move_hint=move,
    )


def make_folders(path: str, mode: int = 0o700) -> None:
    """Create ``path`` and any missing folder above it with ``mode`` less the umask, but
    always usable by this user (``mode``: no write for the group or others, so that the
    folders pass the rule above whatever the umask)."""
    missing = []
    head = os.path.abspath(path)
    while not os.path.exists(head):
        missing.append(head)
        head = os.path.dirname(head)
    for folder in reversed(missing):
        try:
            os.mkdir(folder, mode)
        except FileExistsError:  # another worker made it first: checked all the same
            continue
        made = stat.S_IMODE(os.stat(folder).st_mode)
        if made & 0o700 != 0o700:  # a umask that took this user's own bits off
            os.chmod(folder, made | 0o700)


def secure_cache_dir(path: str, what: str = "compilation cache", env: str = CACHE_ENV) -> str:
    """Create ``path`` (and any missing folder above it) with mode 0700, then check it.

    Returns ``path``; raises :class:`CacheDirError` if other users could change it.
    """
    make_folders(path, 0o700)
    check_cache_dir(path, what, env)
    return path


def enable_compilation_cache(cache_dir: str | None) -> None:
    """Use the persistent XLA cache in this process (unless one is already set).

    The folder is checked even when the cache was set at start-up (through the
    environment a local worker is spawned with): this is the last moment before the
    process loads an executable from it.
    """
    if cache_dir:
        secure_cache_dir(cache_dir)
        import jax

        if not jax.config.jax_compilation_cache_dir:
            jax.config.update("jax_compilation_cache_dir", cache_dir)
            jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
            jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
