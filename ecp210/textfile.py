"""Reading the small text files a user names (a configuration, a reference CSV) safely.

Whatever the path is -- ``/dev/zero``, a FIFO, a folder, a file of gigabytes, bytes that are not
UTF-8 -- :func:`read_text_file` either returns the text or raises one
:class:`~ecp210.errors.ConfigError` line naming the file and what is wrong, without blocking (a
FIFO with no writer is refused, not waited on) and without reading more than ``limit`` bytes.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

from ecp210.errors import ConfigError

KINDS = ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a device"),
         (stat.S_ISBLK, "a device"), (stat.S_ISSOCK, "a socket"))


def read_text_file(path: str | Path, what: str, limit: int) -> str:
    """The UTF-8 text of the regular file ``path`` of at most ``limit`` bytes; ``what`` names
    it in the error (``"reference csv 'x.csv'"``)."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as exc:
        raise ConfigError(f"{what}: cannot read: {exc.strerror}") from None
    except ValueError as exc:  # a NUL byte in the path
        raise ConfigError(f"{what}: cannot read: {exc}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            kind = next((name for test, name in KINDS if test(st.st_mode)), "not a file")
            raise ConfigError(f"{what}: not a regular file ({kind})")
        if st.st_size > limit:
            raise ConfigError(f"{what}: too big ({st.st_size} bytes; at most {limit})")
        with os.fdopen(os.dup(fd), "rb") as f:
            data = f.read(limit + 1)
    except OSError as exc:
        raise ConfigError(f"{what}: cannot read: {exc.strerror}") from None
    finally:
        os.close(fd)
    if len(data) > limit:  # grew while we read it
        raise ConfigError(f"{what}: too big (more than {limit} bytes)")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{what}: not UTF-8 text (byte {data[exc.start]:#04x} at offset "
                          f"{exc.start})") from None
