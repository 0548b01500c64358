"""The pre-shared key file of the robot link: read it (owner-only or refused), write a new one.

Format: one line of hexadecimal (32 random bytes = 64 hex digits from ``write_key``), nothing else;
surrounding whitespace is ignored. Errors name the file and what is wrong with it, never its content.
"""

from __future__ import annotations

import os
import secrets
import stat
from pathlib import Path

from sphere_track.backends.auth import KEY_MAX_BYTES, KEY_MIN_BYTES, PreSharedKey

KEY_BYTES = 32  # what robot-keygen writes: 256 bits, a full HMAC-SHA256 key
_MAX_FILE = 4096  # a key file is one short line; anything larger is the wrong file


class KeyFileError(ValueError):
    """A key file that cannot be used; the message is one line and never contains key material."""


def _looks_like_a_key(path: Path) -> bool:
    """A name that is a key itself, typed where its file's path goes (``backend.key_file=3f9a…``):
    an error naming that file would print the key to the terminal and the CI log."""
    name = str(path)
    return (all(c in "0123456789abcdefABCDEF" for c in name)
            and 2 * KEY_MIN_BYTES <= len(name) <= 2 * KEY_MAX_BYTES)


def load_key(path: str | os.PathLike) -> PreSharedKey:
    """The PSK in ``path``. Refuses a file that group or others may read or write (it must be 0600 or
    0400), a non-regular file, and anything but 128–512 bits of hex."""
    path = Path(path).expanduser()
    try:
        # O_NOFOLLOW is not used: a symlink to a 0600 file is fine, what matters is the file's own mode.
        # O_NONBLOCK: opening a FIFO would wait for a writer; with it, the open returns and the
        # regular-file check below refuses it (no effect on reading a regular file)
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        if _looks_like_a_key(path):
            raise KeyFileError("key file does not exist, and its name is a key's length of hexadecimal digits "
                               "(not shown): give the path of the key's file, not the key") from None
        raise KeyFileError(f"key file {path} does not exist (make one: sphere-track robot-keygen --out {path})") from None
    except OSError as exc:
        raise KeyFileError(f"cannot open key file {path}: {exc.strerror or exc}") from None
    try:
        info = os.fstat(fd)  # the mode of the file we opened, not of whatever the name points to later
        if not stat.S_ISREG(info.st_mode):
            raise KeyFileError(f"key file {path} is not a regular file")
        if info.st_mode & 0o077:
            raise KeyFileError(
                f"key file {path} has mode {stat.S_IMODE(info.st_mode):04o}; it must be readable by its owner "
                f"only (chmod 600 {path})"
            )
        with os.fdopen(fd, "rb", closefd=False) as fh:
            raw = fh.read(_MAX_FILE + 1)
    finally:
        os.close(fd)
    if len(raw) > _MAX_FILE:
        raise KeyFileError(f"key file {path} is larger than {_MAX_FILE} bytes: not a key file")
    text = raw.strip()
    try:
        key = bytes.fromhex(text.decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        raise KeyFileError(f"key file {path} is not one line of hexadecimal digits "
                           "(sphere-track robot-keygen writes one)") from None
    if not KEY_MIN_BYTES <= len(key) <= KEY_MAX_BYTES:
        raise KeyFileError(f"key file {path} holds a {len(key) * 8}-bit key; {KEY_MIN_BYTES * 8} to "
                           f"{KEY_MAX_BYTES * 8} bits are accepted")
    return PreSharedKey(key)


def write_key(path: str | os.PathLike, *, force: bool = False) -> Path:
    """Write a fresh random key to ``path`` with mode 0600 (created so, never widened for a moment).
    Refuses to replace an existing file unless ``force``; with ``force`` the new key is written to a
    sibling temporary file and renamed over the old one, so the old key is never half-overwritten."""
    path = Path(path).expanduser()
    if path.exists() and not force:
        raise KeyFileError(f"{path} exists; not overwriting a key (--force replaces it)")
    if path.is_dir():
        raise KeyFileError(f"{path} is a directory")
    try:
        path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)  # e.g. ~/.config/sphere-track
    except OSError as exc:
        raise KeyFileError(f"cannot create directory {path.parent}: {exc.strerror or exc}") from None
    line = secrets.token_bytes(KEY_BYTES).hex().encode("ascii") + b"\n"
    target = path if not force else path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(target, flags, 0o600)
    except FileExistsError:
        raise KeyFileError(f"{path} exists; not overwriting a key (--force replaces it)") from None
    except OSError as exc:
        raise KeyFileError(f"cannot create key file {path}: {exc.strerror or exc}") from None
    try:
        os.fchmod(fd, 0o600)  # the umask may only have narrowed it; make it exact
        os.write(fd, line)
        os.fsync(fd)
    finally:
        os.close(fd)
    if target != path:
        os.replace(target, path)
    return path
