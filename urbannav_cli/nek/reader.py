"""Read Nek5000 ``#std`` field files and series, memory-mapped and vectorised.

Every failure is a one-line :class:`UrbannavError` naming the file and the reason.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from ..common.errors import fail
from .format import (ENDIAN_TAG, HEADER_BYTES, MAGIC, TAG_BYTES, field_components, float_dtype,
                     int_dtype)

__all__ = ["NekHeader", "NekField", "NekSeries", "read_header", "read_std", "read_series"]


@dataclass
class NekHeader:
    """Header of one ``#std`` file plus the byte offsets derived from it."""

    path: Path
    wdsz: int
    lx1: int
    ly1: int
    lz1: int
    nel: int  # elements in this file
    nelgt: int  # elements in the whole snapshot
    time: float
    istep: int
    fid: int
    nfiles: int
    rdcode: str
    big_endian: bool
    fields: list[tuple[str, int]]  # (name, ncomp) in file order
    size: int  # file size, bytes

    @property
    def ndim(self) -> int:
        return 2 if self.lz1 == 1 else 3

    @property
    def npts(self) -> int:
        return self.lx1 * self.ly1 * self.lz1

    @property
    def map_offset(self) -> int:
        return HEADER_BYTES + TAG_BYTES

    @property
    def data_offset(self) -> int:
        return self.map_offset + 4 * self.nel

    def field_offset(self, name: str) -> int:
        off = self.data_offset
        for fname, ncomp in self.fields:
            if fname == name:
                return off
            off += ncomp * self.nel * self.npts * self.wdsz
        raise KeyError(name)

    @property
    def data_end(self) -> int:
        return self.data_offset + sum(n for _, n in self.fields) * self.nel * self.npts * self.wdsz

    @property
    def metadata_bytes(self) -> int:
        return sum(n for _, n in self.fields) * self.nel * 2 * 4 if self.ndim == 3 else 0

    def has(self, name: str) -> bool:
        return any(f == name for f, _ in self.fields)

    @property
    def scalar_names(self) -> list[str]:
        return [f for f, _ in self.fields if f.startswith("S")]


@dataclass
class NekField:
    """Fields of one file (or one merged snapshot), native-endian arrays.

    ``coords``/``velocity``: (nel, ndim, lz, ly, lx); ``pressure``/``temperature``: (nel, lz, ly, lx);
    ``scalars``: (nel, nscal, lz, ly, lx). Absent fields are ``None``. ``element_ids`` (nel,) are the
    ids as stored (1-based Nek5000, 0-based Neko).
    """

    header: NekHeader
    element_ids: np.ndarray
    coords: np.ndarray | None = None
    velocity: np.ndarray | None = None
    pressure: np.ndarray | None = None
    temperature: np.ndarray | None = None
    scalars: np.ndarray | None = None

    @property
    def time(self) -> float:
        return self.header.time

    @property
    def nel(self) -> int:
        return int(self.element_ids.size)


def _parse_int(tokens, i, path, what):
    try:
        return int(tokens[i])
    except (IndexError, ValueError):
        fail(f"{path}: bad #std header: {what} is {tokens[i] if i < len(tokens) else 'missing'!r}")


def read_header(path) -> NekHeader:
    """Parse and validate the header, endian tag and file size of a ``#std`` file."""
    path = Path(path)
    head, size = _read_head(path)
    try:
        text = head[:HEADER_BYTES].decode("ascii")
    except UnicodeDecodeError:
        fail(f"{path}: #std header is not ASCII")
    tokens = text.split()
    wdsz = _parse_int(tokens, 1, path, "wdsz")
    lx1, ly1, lz1 = (_parse_int(tokens, i, path, n) for i, n in ((2, "lx1"), (3, "ly1"), (4, "lz1")))
    nel = _parse_int(tokens, 5, path, "nel")
    nelgt = _parse_int(tokens, 6, path, "nelgt")
    try:
        time = float(tokens[7].replace("D", "E"))
    except (IndexError, ValueError):
        fail(f"{path}: bad #std header: time is not a number")
    istep = _parse_int(tokens, 8, path, "istep")
    fid = _parse_int(tokens, 9, path, "fid")
    nfiles = _parse_int(tokens, 10, path, "nfiles")
    rdcode = tokens[11] if len(tokens) > 11 else ""
    _check_dimensions(path, wdsz, lx1, ly1, lz1, nel, nelgt)
    try:
        fields = field_components(rdcode, 2 if lz1 == 1 else 3)
    except ValueError as exc:
        fail(f"{path}: bad #std header: {exc}")
    if not fields:
        fail(f"{path}: bad #std header: empty rdcode")
    big = _big_endian(path, head[HEADER_BYTES:HEADER_BYTES + TAG_BYTES])
    hdr = NekHeader(path, wdsz, lx1, ly1, lz1, nel, nelgt, time, istep, fid, nfiles, rdcode, big, fields, size)
    _check_size(hdr)
    return hdr


def _read_head(path: Path) -> tuple[bytes, int]:
    """The header and endian tag bytes of ``path`` and its size in bytes; fails on a missing file, one
    without the ``#std`` magic (naming the legacy ``.fld`` format when it looks like one) or a
    truncated header."""
    if not path.is_file():
        fail(f"{path}: Nek5000 field file not found")
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(HEADER_BYTES + TAG_BYTES)
    if not head.startswith(MAGIC):
        kind = "legacy .fld format" if re.search(r"\.fld\d*$", path.name) or _looks_legacy(head) \
            else "not a Nek5000 #std file"
        fail(f"{path}: {kind} (no '#std' header); only #std field files are supported")
    if len(head) < HEADER_BYTES + TAG_BYTES:
        fail(f"{path}: truncated at byte {size}, expected at least {HEADER_BYTES + TAG_BYTES} (header)")
    return head, size


def _check_dimensions(path: Path, wdsz: int, lx1: int, ly1: int, lz1: int, nel: int, nelgt: int) -> None:
    """Fail unless the header's word size, polynomial order and element counts are consistent."""
    if wdsz not in (4, 8):
        fail(f"{path}: bad #std header: wdsz {wdsz}, expected 4 or 8")
    if min(lx1, ly1, lz1) < 1 or nel < 1 or nelgt < nel:
        fail(f"{path}: bad #std header: lx1/ly1/lz1 = {lx1}/{ly1}/{lz1}, nel = {nel}, nelgt = {nelgt}")
    if ly1 != lx1 or lz1 not in (1, lx1):  # Nek5000/Neko: lx1 = ly1, and lz1 = lx1 (3D) or 1 (2D)
        fail(f"{path}: bad #std header: inconsistent polynomial order lx1/ly1/lz1 = {lx1}/{ly1}/{lz1} "
             f"(expected ly1 = lx1 and lz1 = lx1 or 1)")


def _big_endian(path: Path, tag: bytes) -> bool:
    """Whether the 4-byte endian ``tag`` (float32 6.54321) is big-endian; fails if it is neither."""
    if np.frombuffer(tag, "<f4")[0] == ENDIAN_TAG:
        return False
    if np.frombuffer(tag, ">f4")[0] == ENDIAN_TAG:
        return True
    fail(f"{path}: endian tag not found (bytes 132-135 are {tag.hex()}, expected float32 6.54321)")


def _check_size(hdr: NekHeader) -> None:
    """Fail unless the file's size is what its header implies, with or without min/max metadata."""
    path, size, lx1, ly1, lz1 = hdr.path, hdr.size, hdr.lx1, hdr.ly1, hdr.lz1
    if size < hdr.data_end:
        fail(f"{path}: truncated at byte {size}, expected {hdr.data_end} for {hdr.nel} elements of '{hdr.rdcode}'")
    if size not in (hdr.data_end, hdr.data_end + hdr.metadata_bytes):
        if size < hdr.data_end + hdr.metadata_bytes:
            fail(f"{path}: truncated at byte {size}, expected {hdr.data_end + hdr.metadata_bytes} "
                 f"(min/max metadata cut short)")
        # a header that understates the data (e.g. lx1 edited 6 -> 5) would silently misread every element
        fail(f"{path}: file size {size} bytes disagrees with its header (lx1/ly1/lz1 = {lx1}/{ly1}/{lz1}, "
             f"nel = {hdr.nel}, wdsz = {hdr.wdsz}, rdcode '{hdr.rdcode}' imply {hdr.data_end} bytes, or "
             f"{hdr.data_end + hdr.metadata_bytes} with min/max metadata)")


def _looks_legacy(head: bytes) -> bool:
    return bool(re.match(rb"\s*\d+\s+\d+\s+\d+\s+\d+", head[:80]))


def _element_index(nel: int, elements, path) -> np.ndarray | slice:
    if elements is None:
        return slice(None)
    idx = np.asarray(elements, dtype=np.int64)
    if idx.ndim != 1 or (idx.size and (idx.min() < 0 or idx.max() >= nel)):
        fail(f"{path}: element positions out of range 0..{nel - 1}")
    return idx


def _check_finite(arr: np.ndarray, name: str, path: Path, ids: np.ndarray) -> None:
    finite = np.isfinite(arr)
    if not finite.all():
        bad = np.argwhere(~finite)[0]
        fail(f"{path}: NaN/Inf in field {name} at element id {int(ids[bad[0]])} (file position {bad[0]}), "
             f"index {tuple(int(b) for b in bad[1:])}")


FIELD_ATTR = {"X": "coords", "U": "velocity", "P": "pressure", "T": "temperature"}


def read_std(path, elements=None, fields: Sequence[str] | None = None, check_finite: bool = True,
             header: NekHeader | None = None) -> NekField:
    """Read a ``#std`` file, memory-mapped; only the selected elements and fields are copied.

    ``elements``: positions in the file (0-based, any order), default all. ``fields``: subset of
    ``"X" "U" "P" "T" "S"`` (default all present). Values keep the file's precision (float32 for
    wdsz 4, float64 for wdsz 8), in native byte order. NaN/Inf is an error unless ``check_finite=False``.
    """
    hdr = header or read_header(path)
    path = hdr.path
    wanted = set(fields) if fields is not None else {"X", "U", "P", "T", "S"}
    sel = _element_index(hdr.nel, elements, path)
    mm = np.memmap(path, dtype=np.uint8, mode="r")
    ids = np.ndarray((hdr.nel,), dtype=int_dtype(hdr.big_endian), buffer=mm, offset=hdr.map_offset)
    ids = ids[sel].astype(np.int64)
    fdt = float_dtype(hdr.wdsz, hdr.big_endian)
    native = fdt.newbyteorder("=")
    out = NekField(header=hdr, element_ids=ids)
    shape3 = (hdr.lz1, hdr.ly1, hdr.lx1)
    scalars = []
    for name, ncomp in hdr.fields:
        letter = name[0]
        if letter not in wanted:
            continue
        view = np.ndarray((hdr.nel, ncomp) + shape3, dtype=fdt, buffer=mm, offset=hdr.field_offset(name))
        arr = np.asarray(view[sel], dtype=native)
        if check_finite:
            _check_finite(arr, name, path, ids)
        if letter == "S":
            scalars.append(arr[:, 0])
        else:
            setattr(out, FIELD_ATTR[letter], arr if letter in "XU" else arr[:, 0])
    if scalars:
        out.scalars = np.stack(scalars, axis=1)
    del mm
    return out


# ---------------------------------------------------------------------------------------- series

@dataclass
class NekSeries:
    """A time series of ``#std`` snapshots, each made of ``nfiles`` files merged by element map.

    ``steps[i]`` lists the headers of snapshot ``i`` in fid order. ``order`` (nelgt,) sorts the
    concatenated element maps of a snapshot into global element order; ``base`` is 1 (Nek5000) or
    0 (Neko). :meth:`read` returns arrays in global element order.
    """

    source: Path
    steps: list[list[NekHeader]]
    base: int
    _maps: dict = field(default_factory=dict, repr=False)

    def __len__(self) -> int:
        return len(self.steps)

    @property
    def first(self) -> NekHeader:
        return self.steps[0][0]

    @property
    def nelgt(self) -> int:
        return self.first.nelgt

    @property
    def lx1(self) -> int:
        return self.first.lx1

    @property
    def times(self) -> np.ndarray:
        return np.array([s[0].time for s in self.steps])

    @property
    def files(self) -> list[Path]:
        return [h.path for step in self.steps for h in step]

    def element_ids(self, i: int) -> np.ndarray:
        """Concatenated element maps (as stored) of snapshot ``i``, in fid order."""
        if i not in self._maps:
            maps = []
            for h in self.steps[i]:
                mm = np.memmap(h.path, dtype=int_dtype(h.big_endian), mode="r", offset=h.map_offset, shape=(h.nel,))
                maps.append(np.asarray(mm, dtype=np.int64))
            ids = np.concatenate(maps)
            if np.unique(ids).size != ids.size:
                fail(f"{self.steps[i][0].path}: duplicate element ids in the element maps of this snapshot")
            _check_id_range(ids, self.steps[i], self.nelgt)
            self._maps[i] = ids
        return self._maps[i]

    def global_ids(self, i: int = 0) -> np.ndarray:
        """Sorted global element ids (0-based) of snapshot ``i``: row k of :meth:`read` is element ids[k]."""
        return np.sort(self.element_ids(i)) - self.base

    def geometry_step(self) -> int:
        for i, step in enumerate(self.steps):
            if all(h.has("X") for h in step):
                return i
        fail(f"{self.source}: no snapshot of the series holds coordinates (rdcode X)")

    def read(self, i: int, fields: Sequence[str] = ("U",), check_finite: bool = True) -> NekField:
        """Snapshot ``i`` merged over its files, in global element order.

        Missing ``X`` is taken from the first snapshot that has it (the mesh is fixed).
        """
        step = self.steps[i]
        want = list(fields)
        parts = [read_std(h.path, fields=[f for f in want if h.has(f) or f == "S"], check_finite=check_finite,
                          header=h) for h in step]
        ids = np.concatenate([p.element_ids for p in parts])
        order = np.argsort(ids, kind="stable")
        if not np.array_equal(ids[order], self.global_ids(0) + self.base):
            _check_id_range(ids, step, self.nelgt)
            fail(f"{step[0].path}: element map of this snapshot differs from {self.steps[0][0].path}'s "
                 f"(duplicate or missing element ids)")
        out = NekField(header=step[0], element_ids=ids[order])
        for letter, attr in list(FIELD_ATTR.items()) + [("S", "scalars")]:
            if letter not in want:
                continue
            arrays = [getattr(p, attr) for p in parts]
            if all(a is not None for a in arrays):
                setattr(out, attr, np.concatenate(arrays)[order])
            elif letter == "X":
                gi = self.geometry_step()
                geo = self.read(gi, fields=("X",), check_finite=check_finite)
                if not np.array_equal(np.sort(self.element_ids(gi)), ids[order]):
                    fail(f"{step[0].path}: element map differs from the geometry file {self.steps[gi][0].path}")
                out.coords = geo.coords
            elif any(a is not None for a in arrays):
                fail(f"{step[0].path}: field {letter} present in only some files of this snapshot")
        return out


def _check_id_range(ids: np.ndarray, step: list[NekHeader], nelgt: int) -> None:
    """Element ids must be 1..nelgt (Nek5000) or 0..nelgt-1 (Neko): unique ids outside both are corrupt."""
    lo, hi = int(ids.min()), int(ids.max())
    if lo < 0 or hi > nelgt or (lo == 0 and hi == nelgt):
        pos = int(np.argmax((ids < 0) | (ids > nelgt))) if (lo < 0 or hi > nelgt) else int(np.argmax(ids == nelgt))
        fid = int(np.searchsorted(np.cumsum([h.nel for h in step]), pos, side="right"))
        fail(f"{step[min(fid, len(step) - 1)].path}: element id {int(ids[pos])} out of range "
             f"(nelgt = {nelgt}: ids must be 1..{nelgt} or 0..{nelgt - 1})")


def _check_consistent(steps: list[list[NekHeader]], source: Path) -> None:
    ref = prev = steps[0][0]
    for step in steps:
        for h in step:
            if h.nelgt != ref.nelgt:
                fail(f"{h.path}: element count nelgt = {h.nelgt} disagrees with {ref.path} (nelgt = {ref.nelgt})")
            if (h.lx1, h.ly1, h.lz1) != (ref.lx1, ref.ly1, ref.lz1):
                fail(f"{h.path}: polynomial order {h.lx1}x{h.ly1}x{h.lz1} disagrees with {ref.path} "
                     f"({ref.lx1}x{ref.ly1}x{ref.lz1})")
        if step is not steps[0] and not step[0].time > prev.time:
            fail(f"{step[0].path}: time {step[0].time:g} does not follow {prev.path}'s {prev.time:g} "
                 f"(snapshots out of order, repeated or missing from the series)")
        prev = step[0]
        total = sum(h.nel for h in step)
        if total != ref.nelgt:
            fail(f"{step[0].path}: the {len(step)} file(s) of this snapshot hold {total} elements, "
                 f"header says nelgt = {ref.nelgt}")


def _step_files(first: Path, name_for_fid) -> list[NekHeader]:
    h0 = read_header(first)
    headers = [h0] + [read_header(name_for_fid(k)) for k in range(1, h0.nfiles)]
    return headers


def _parse_series_file(path: Path) -> tuple[str, int, int]:
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        fail(f"{path}: unreadable series file ({exc})")
    entries = {}
    for line in text.splitlines():
        if ":" in line:
            key, value = line.split(":", 1)
            entries[key.strip().lower()] = value.strip()
    for key in ("filetemplate", "firsttimestep", "numtimesteps"):
        if key not in entries:
            fail(f"{path}: series file lacks '{key}:'")
    try:
        first, num = int(entries["firsttimestep"]), int(entries["numtimesteps"])
    except ValueError:
        fail(f"{path}: firsttimestep/numtimesteps must be integers")
    if num < 1:
        fail(f"{path}: numtimesteps = {num}, need at least 1")
    return entries["filetemplate"], first, num


def read_series(path, steps: Sequence[int] | None = None) -> NekSeries:
    """Open a ``.nek5000`` series file, or a directory of ``<case>0.f%05d`` files (one case).

    Headers of every file are read and checked (element counts, polynomial order); field data are
    read lazily by :meth:`NekSeries.read`. ``steps`` restricts to those snapshot positions.
    """
    path = Path(path)
    if path.is_dir():
        pattern = re.compile(r"^(?P<case>.+)0\.f(?P<step>\d{5})$")
        found: dict[str, list[int]] = {}
        for p in sorted(path.iterdir()):
            m = pattern.match(p.name)
            if m and p.is_file():
                found.setdefault(m["case"], []).append(int(m["step"]))
        if not found:
            fail(f"{path}: no <case>0.f%05d field files in this directory")
        if len(found) > 1:
            fail(f"{path}: several cases in this directory ({', '.join(sorted(found))}); pass a .nek5000 file")
        case, numbers = next(iter(found.items()))
        numbers.sort()
        gaps = [n for n in range(numbers[0], numbers[-1] + 1) if n not in set(numbers)]
        if gaps:
            fail(f"{path / f'{case}0.f{gaps[0]:05d}'}: missing from the series {case}0.f{numbers[0]:05d}.."
                 f"{case}0.f{numbers[-1]:05d} ({len(gaps)} snapshot(s) absent; a gap would skew the time axis)")

        def name(k, n):
            return path / f"{case}{k}.f{n:05d}"
    elif path.is_file():
        template, first, num = _parse_series_file(path)
        nspec = len(re.findall(r"%0?\d*d", template))
        if nspec not in (1, 2):
            fail(f"{path}: filetemplate {template!r} needs one or two %d fields (file id, step)")
        numbers = list(range(first, first + num))

        def name(k, n):
            return path.parent / (template % ((k, n) if nspec == 2 else (n,)))
    else:
        fail(f"{path}: Nek5000 case not found (expected a .nek5000 file or a directory)")
    if steps is not None:
        numbers = [numbers[i] for i in steps]
    all_steps = []
    for n in numbers:
        first_file = name(0, n)
        headers = _step_files(first_file, lambda k, n=n: name(k, n))
        if headers[0].nfiles > 1 and path.is_file() and nspec == 1:
            fail(f"{first_file}: nfiles = {headers[0].nfiles} but the filetemplate has no file-id field")
        all_steps.append(headers)
    _check_consistent(all_steps, path)
    series = NekSeries(source=path, steps=all_steps, base=0)
    ids = series.element_ids(0)
    series.base = 0 if ids.min() == 0 else 1
    return series
