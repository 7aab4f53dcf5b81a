"""Crash-left session files: clear the superblock's open-for-write flags, as `h5clear -s` does.

A recorder killed mid-way leaves its file marked as open for (SWMR) write, and the
superblock's end-of-file address where it was at the switch to SWMR. Readers that ask for
SWMR read it fine, but plain `h5py.File(path, "r")`, HDFView and robomimic's scripts
refuse it. The data up to the last flush are intact (the writer orders its writes for
SWMR readers), so only the flag byte, the end-of-file address (raised to the file's
size, as `h5clear -s -i` does) and the superblock's checksum change; the file is not
copied. HDF5's own tool (`h5clear`, Debian's hdf5-tools) is not a pip
dependency, so the same few bytes are written here, after checking that the stored
checksum matches the one computed, i.e. that the layout read is the one written.
"""

from __future__ import annotations

import os
import struct
import sys
from dataclasses import dataclass
from pathlib import Path

from teleop.errors import SessionError

SIGNATURE = b"\x89HDF\r\n\x1a\n"
WRITE_FLAGS = 0x01 | 0x04        # H5F_SUPER_WRITE_ACCESS | H5F_SUPER_SWMR_WRITE_ACCESS (file consistency flags)


def lookup3(data: bytes, initval: int = 0) -> int:
    """Bob Jenkins' lookup3 `hashlittle`, HDF5's metadata checksum (H5_checksum_lookup3)."""
    m = 0xFFFFFFFF

    def rot(x, k):
        return ((x << k) | (x >> (32 - k))) & m

    n = len(data)
    a = b = c = (0xDEADBEEF + n + initval) & m
    if n == 0:
        return c
    padded = data + bytes(-n % 12)
    words = struct.unpack(f"<{len(padded) // 4}I", padded)
    blocks = (n - 1) // 12             # every full block but the last is mixed; the last is finalised
    for i in range(blocks):
        a = (a + words[3 * i]) & m
        b = (b + words[3 * i + 1]) & m
        c = (c + words[3 * i + 2]) & m
        a = (a - c) & m; a ^= rot(c, 4); c = (c + b) & m
        b = (b - a) & m; b ^= rot(a, 6); a = (a + c) & m
        c = (c - b) & m; c ^= rot(b, 8); b = (b + a) & m
        a = (a - c) & m; a ^= rot(c, 16); c = (c + b) & m
        b = (b - a) & m; b ^= rot(a, 19); a = (a + c) & m
        c = (c - b) & m; c ^= rot(b, 4); b = (b + a) & m
    a = (a + words[3 * blocks]) & m      # the tail, zero-padded, adds the same as the C switch
    b = (b + words[3 * blocks + 1]) & m
    c = (c + words[3 * blocks + 2]) & m
    c ^= b; c = (c - rot(b, 14)) & m
    a ^= c; a = (a - rot(c, 11)) & m
    b ^= a; b = (b - rot(a, 25)) & m
    c ^= b; c = (c - rot(b, 16)) & m
    a ^= c; a = (a - rot(c, 4)) & m
    b ^= a; b = (b - rot(a, 14)) & m
    c ^= b; c = (c - rot(b, 24)) & m
    return c


@dataclass(frozen=True)
class Superblock:
    offset: int        # bytes from the file start (0, or after a user block: 512, 1024, ...)
    version: int
    flags: int
    size: int          # bytes covered by the checksum, the checksum included
    offset_bytes: int  # the file's "size of offsets" (addresses are this many bytes, little-endian)


def read_superblock(path: Path) -> Superblock:
    """The superblock of an HDF5 file (versions 2 and 3 carry the flags `repair` clears)."""
    size = path.stat().st_size
    with open(path, "rb") as f:
        offset = 0
        while offset + 12 <= size:
            f.seek(offset)
            head = f.read(12)
            if head[:8] == SIGNATURE:
                version, size_offsets = head[8], head[9]
                if version not in (2, 3):
                    return Superblock(offset, version, 0, 0, size_offsets)
                length = 12 + 4 * size_offsets + 4
                f.seek(offset)
                raw = f.read(length)
                if len(raw) < length or lookup3(raw[:-4]) != struct.unpack("<I", raw[-4:])[0]:
                    raise SessionError(f"{path}: the HDF5 superblock's checksum does not match; not repaired")
                return Superblock(offset, version, head[11], length, size_offsets)
            offset = 512 if offset == 0 else 2 * offset
    raise SessionError(f"{path} is not an HDF5 file (no superblock signature)")


def needs_repair(path: str | Path) -> bool:
    """True when the file is marked open for write (a recorder died before closing it)."""
    path = Path(path)
    return read_superblock(path).flags & WRITE_FLAGS != 0


def _open_elsewhere(path: Path) -> int | None:
    """The pid of another process holding the file open (Linux /proc), else None."""
    target = path.resolve()
    proc = Path("/proc")
    if not proc.is_dir():
        return None
    for pid_dir in proc.iterdir():
        if not pid_dir.name.isdigit() or int(pid_dir.name) == os.getpid():
            continue
        try:
            for fd in (pid_dir / "fd").iterdir():
                if Path(os.readlink(fd)) == target:
                    return int(pid_dir.name)
        except OSError:
            continue
    return None


def repair(path: str | Path) -> bool:
    """Clear the open-for-write flags of a crash-left file; True if it needed it.
    Refuses a file another process still has open (a recording in progress)."""
    path = Path(path)
    if not path.is_file():
        raise SessionError(f"{path}: no such file")
    sb = read_superblock(path)
    if not sb.flags & WRITE_FLAGS:
        return False
    pid = _open_elsewhere(path)
    if pid is not None:
        raise SessionError(f"{path} is open in process {pid} (a recording in progress?); not repaired")
    with open(path, "r+b") as f:
        f.seek(sb.offset)
        raw = bytearray(f.read(sb.size))
        raw[11] &= ~WRITE_FLAGS & 0xFF
        n = sb.offset_bytes        # addresses: base, superblock extension, end of file, root group
        base = int.from_bytes(raw[12:12 + n], "little")
        eoa = slice(12 + 2 * n, 12 + 3 * n)
        end = max(int.from_bytes(raw[eoa], "little"), path.stat().st_size - base)
        raw[eoa] = end.to_bytes(n, "little")
        raw[-4:] = struct.pack("<I", lookup3(bytes(raw[:-4])))
        f.seek(sb.offset)
        f.write(raw)
        f.flush()
        os.fsync(f.fileno())
    return True


def repair_folder(folder: str | Path) -> list[Path]:
    """Repair every crash-left .h5 directly in `folder` and say so on stderr; the files
    repaired. `record` and `teleop --record` run it on their output folder first."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    fixed = []
    for p in sorted(folder.glob("*.h5")):
        try:
            if repair(p):
                fixed.append(p)
                print(f"repaired {p} (left open for write by a run that was killed)", file=sys.stderr)
        except SessionError:
            continue            # not ours to judge here (not HDF5, or being written): left as it is
    return fixed
