"""Pseudo-terminal pairs for the byte-level emulators: the emulator holds the master side, the
driver opens the slave path like a USB serial port (``/dev/pts/N``)."""

from __future__ import annotations

import os
import tty

__all__ = ["open_pty"]


def open_pty() -> tuple[int, int, str]:
    """(master_fd, slave_fd, slave_path), the slave in raw mode (no echo, no line editing, no
    CR/LF translation — the bytes pass through as on a real serial line). Keep the slave fd
    open while serving: with no slave open, reads on the master fail with EIO."""
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    return master, slave, os.ttyname(slave)
