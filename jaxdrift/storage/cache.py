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


def check_cache_dir(path: str, what: str = "compilation cache", env: str = CACHE_ENV) -> None:
    """Raise :class:`CacheDirError` unless only this user (and root) can change ``path``.

    Both the path as given and the folder it resolves to are checked, so a symbolic link
    neither hides an unsafe target nor sits in a folder where others could replace it.
    ``what`` and ``env`` name the cache and the variable that moves it, in the message.
    """
    CACHE_ENV = env  # noqa: N806  (the messages below name the cache's own variable)
    harm = HARM.get(what, "plant entries that are read back as results")
    uid = os.geteuid()
    given, real = os.path.abspath(path), os.path.realpath(path)
    st = os.stat(real)
    if not stat.S_ISDIR(st.st_mode):
        raise CacheDirError(f"{what} {path}: not a folder")
    if st.st_uid != uid:
        raise CacheDirError(
            f"{what} {path} belongs to uid {st.st_uid}, not to this user "
            f"(uid {uid}), who could {harm}; use a folder of "
            f"your own (set {CACHE_ENV}=DIR, or {CACHE_ENV}=off to run without the cache)"
        )
    if _others_can_write(st.st_mode):
        raise CacheDirError(
            f"{what} {path} is writable by other users "
            f"(mode {stat.S_IMODE(st.st_mode):04o}), who could {harm}; run "
            f"`chmod 700 {path}` (and empty it if you do not trust what is there), or choose "
            f"another folder with {CACHE_ENV}=DIR"
        )
    parents = set()
    for start in (given, real):
        head = os.path.dirname(start)
        while True:
            parents.add(head)
            if head == os.path.dirname(head):
                break
            head = os.path.dirname(head)
    for parent in sorted(parents, key=len):
        pst = os.stat(parent)
        if pst.st_uid not in (uid, 0) or (
            _others_can_write(pst.st_mode) and not pst.st_mode & stat.S_ISVTX
        ):
            raise CacheDirError(
                f"{what} {path}: the folder {parent} above it (uid {pst.st_uid}, "
                f"mode {stat.S_IMODE(pst.st_mode):04o}) lets another user rename the cache "
                f"and put their own in its place; run `chmod o-w,g-w {parent}` (or "
                f"`chmod +t {parent}`), or choose another folder with {CACHE_ENV}=DIR"
            )


def secure_cache_dir(path: str, what: str = "compilation cache", env: str = CACHE_ENV) -> str:
    """Create ``path`` (and any missing folder above it) with mode 0700, then check it.

    Returns ``path``; raises :class:`CacheDirError` if other users could change it.
    """
    missing = []
    head = os.path.abspath(path)
    while not os.path.exists(head):
        missing.append(head)
        head = os.path.dirname(head)
    for folder in reversed(missing):
        try:
            os.mkdir(folder, 0o700)
        except FileExistsError:  # another worker made it first: checked below all the same
            continue
        os.chmod(folder, 0o700)  # the umask may have taken bits off; never adds them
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
