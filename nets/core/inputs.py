"""Reading scan sequences and targets (SPEC section 7), numpy + trimesh only.

A source is a folder of per-frame ``.ply/.obj/.stl/.off/.glb`` files (point
clouds or meshes; frame order = natural sort of the file names; hidden files
such as macOS ``._0000.ply`` are skipped) or one ``.npz`` with ``points``
(F, N, 3); each frame is read as at most :data:`SCAN_POINTS` points (a mesh's surface sampled by area,
:func:`scan_points`). A target is one such file. Vertex order is the file's own (loaded
without merging or reordering). Problems raise :class:`InputError` with one
line that names the file, says what is wrong and what to do.

:func:`open_source` reads a source lazily (:class:`Source`: the frame names,
then the frames chunk by chunk, as often as needed), so a long sequence is
never all in memory; :func:`load_source` reads it all. The plausibility
checks (units, up axis, T-pose, islands) are in :mod:`nets.core.checks`.
"""
from __future__ import annotations

import re
import tokenize
import zipfile
from pathlib import Path

import numpy as np

from .checks import InputError, check_faces, check_tpose, normalise_target

FORMATS = (".ply", ".obj", ".stl", ".off", ".glb")
MIN_POINTS = 64


def check_points(points, what: str) -> np.ndarray:
    """(N, 3) float32 points, or InputError naming ``what`` (a file name) and the problem."""
    try:
        with np.errstate(all="ignore"):
            p = np.asarray(points, dtype=np.float32)
    except (TypeError, ValueError) as e:
        raise InputError(f"{what}: the points are not numbers ({e})") from None
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"{what}: expected N x 3 points, got shape {p.shape}")
    if len(p) < MIN_POINTS:
        raise InputError(f"{what}: only {len(p)} points; give at least {MIN_POINTS} (a scan of a whole body)")
    if not np.isfinite(p).all():
        raise InputError(f"{what}: contains NaN, infinite or too large coordinates; clean the file first")
    return p


def check_target(points, faces=None, what: str = "target") -> np.ndarray:
    """A target must be one standing human in T-pose (SPEC 4), Z up, in metres; returns its (V, 3) points.

    Refuses what :func:`nets.core.checks.prepare_target` would have to convert (units, up axis, stray
    islands): convert first, e.g. with the command's ``--units``, ``--up``, ``--keep-largest-island``.
    """
    V = check_points(points, what)
    body = normalise_target(V, faces, what)
    if not body.fix.identity or body.kept is not None:
        done = "; ".join(n.split(": ", 1)[-1].split(" (--")[0] for n in body.fix.notes)
        raise InputError(f"{what} must be in metres with Z up, facing -Y (SPEC 2, 4) and would need converting "
                         f"({done}); convert it first (the command does it, with --units, --up, --keep-largest-island)")
    check_tpose(V, body.faces, what)
    return V


def subsample(points: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """At most n of the points, a seeded random subset (the same in every runtime)."""
    if len(points) <= n:
        return points
    return points[np.random.default_rng(seed).choice(len(points), n, replace=False)]


def target_samples(vertices: np.ndarray, faces, n: int, seeds) -> list:
    """n points of the target for SKR per seed: area-weighted surface samples of a mesh (with faces of some
    area), else seeded subsets of its points. One trimesh mesh serves every seed: its face areas, computed
    once, took 150 MB and 0.2 s each time on a 219,368-vertex target (a scratch run, not recorded)."""
    if faces is not None and len(faces):
        import trimesh
        mesh = trimesh.Trimesh(vertices, faces, process=False)
        if (mesh.area_faces > 0).any():
            return [np.asarray(mesh.sample(n, seed=s), np.float32) for s in seeds]
    return [subsample(np.asarray(vertices, np.float32), n, s) for s in seeds]


def target_sample(vertices: np.ndarray, faces, n: int, seed: int = 0) -> np.ndarray:
    """One of :func:`target_samples`."""
    return target_samples(vertices, faces, n, [seed])[0]


# PLY's scalar types (the names of the 1.0 format and their common aliases) as numpy's, and their sizes
_PLY_NP = {"char": "i1", "uchar": "u1", "int8": "i1", "uint8": "u1", "short": "i2", "ushort": "u2", "int16": "i2",
           "uint16": "u2", "int": "i4", "uint": "u4", "int32": "i4", "uint32": "u4", "float": "f4",
           "float32": "f4", "double": "f8", "float64": "f8"}
_PLY_BYTES = {k: np.dtype(v).itemsize for k, v in _PLY_NP.items()}
_PLY_HEADER = 1 << 16          # bytes read to find the header (a few hundred; a binary frame is not read whole for it
#                                 a second time): past this the file is left to trimesh to judge


def _ply_header(data: bytes):
    """(ascii, little-endian, the body's start, [(element, count, [(bytes, list count bytes or None, name, type,
    list count type or None)])]) of a PLY file's first bytes, or None where the header cannot be told (trimesh
    then says what is wrong)."""
    end = data.find(b"end_header")
    start = data.find(b"\n", end) + 1 if end >= 0 else 0
    if end < 0 or start == 0:
        return None
    lines = data[:end].decode("latin-1").splitlines()
    if not lines or "ply" not in lines[0].lower() or len(lines) < 2:
        return None
    fmt, elements = lines[1].lower(), []
    try:
        for ln in lines[2:]:
            t = ln.split()
            if t and t[0] == "element":
                elements.append((t[1], int(t[2]), []))
            elif t and t[0] == "property" and elements:
                if t[1] == "list":
                    elements[-1][2].append((_PLY_BYTES[t[3]], _PLY_BYTES[t[2]], t[4], t[3], t[2]))
                else:
                    elements[-1][2].append((_PLY_BYTES[t[1]], None, t[2], t[1], None))
    except (IndexError, ValueError, KeyError):
        return None
    return "ascii" in fmt, "big" not in fmt, start, elements


def _ply_row_short(tokens: list, props) -> bool:
    """Whether an ASCII row (its numbers as text) holds fewer numbers than the properties ask (a list: its
    length, then that many)."""
    at = 0
    for _, counter, *_ in props:
        if counter is None:
            at += 1
            continue
        if at >= len(tokens):
            return True
        try:
            at += 1 + int(float(tokens[at]))
        except ValueError:
            return False                               # not a number: trimesh's to judge
    return len(tokens) < at


def _ply_plural(name: str, n: int) -> str:
    word = {"vertex": "vertices", "face": "faces", "edge": "edges"}.get(name, name + "s")
    return f"{n} {word if n != 1 else name}"


def _uints(buf: np.ndarray, at: np.ndarray, nbytes: int, little: bool) -> np.ndarray:
    """The unsigned integers of ``nbytes`` bytes at the offsets ``at`` of a byte buffer (a PLY list's lengths)."""
    v = np.zeros(len(at), np.int64)
    for k in range(nbytes):
        v |= buf[at + (k if little else nbytes - 1 - k)].astype(np.int64) << (8 * k)
    return v


def _ply_runs(buf: np.ndarray, at: int, count: int, props, little: bool):
    """The rows of a binary PLY element that holds lists, walked exactly: ([(offset, row bytes, rows, [(the list's
    offset in the row, its length)])], the offset after the element) in runs of rows of one layout, or (None, the
    whole rows held) where the buffer ends first. trimesh takes the first row's list lengths for every row (so
    does a check by the size alone): a mesh mixing triangles and quads, as Blender's PLY exporter writes one, did
    not fit that."""
    runs, row, window = [], 0, 4096
    while row < count:
        pos, lists = at, []
        for nbytes, counter, *_ in props:
            if counter is None:
                pos += nbytes
                continue
            if pos + counter > len(buf):
                return None, row
            n = int(_uints(buf, np.array([pos]), counter, little)[0])
            lists.append((pos - at, n))
            pos += counter + n * nbytes
        size = pos - at
        if pos > len(buf) or size <= 0:
            return None, row
        k = min(count - row, window, (len(buf) - at) // size)
        same = np.ones(k, bool)
        for (off, n), (_, counter, *_) in zip(lists, [q for q in props if q[1] is not None]):
            same &= _uints(buf, at + off + size * np.arange(k), counter, little) == n
        k = int(np.argmin(same)) if not same.all() else k
        window = min(window * 2, 1 << 20) if k == window else 4096
        runs.append((at, size, k, lists))
        at += k * size
        row += k
    return runs, at


def _check_ply(path: Path, what: str):
    """:func:`check_ply`; returns None, or for a binary file whose lists' lengths vary from row to row (which
    trimesh cannot read) (little-endian, the header's elements, each element's runs as :func:`_ply_runs` gives
    them, the body as bytes) for :func:`_read_ply_lists`."""
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = _ply_header(f.read(min(size, _PLY_HEADER)))
        if head is None:
            return None
        ascii_, little, start, elements = head
        short = None                                   # (element, rows promised, rows held, why, cut short)
        if ascii_:
            f.seek(start)
            rows = f.read().decode("utf-8", "replace").splitlines()     # as trimesh splits them: a row a line
            at = 0
            for name, count, props in elements:
                got = rows[at:at + count]
                at += count
                if all(c is None for _, c, *_ in props):    # no list: a row needs one number a property
                    need = len(props)
                    bad = next((i for i, r in enumerate(got) if len(r.split()) < need), None)
                else:
                    bad = next((i for i, r in enumerate(got) if _ply_row_short(r.split(), props)), None)
                if bad is not None:                    # its last line cut through, or a row damaged in it
                    cut = at - count + bad == len(rows) - 1
                    short = (name, count, bad, f" whole ones ({'the last' if cut else f'row {bad + 1}'} has "
                                               f"{len(got[bad].split())} numbers, fewer than its properties)", cut)
                    break
                if len(got) < count:
                    short = (name, count, len(got), "", True)
                    break
        else:
            at = start
            for name, count, props in elements:        # first as trimesh reads it: the first row's list lengths
                if count == 0:
                    continue
                row = 0
                for nbytes, counter, *_ in props:
                    if counter is None:
                        row += nbytes
                    else:
                        f.seek(at + row)
                        blob = f.read(counter)
                        if len(blob) < counter:
                            row = None
                            break
                        n = int.from_bytes(blob, "little" if little else "big")
                        row += counter + n * nbytes
                if row is None or at + count * row > size:
                    break
                at += count * row
            else:
                if at == size:                         # the common case: every row as the first, the size exact
                    return None
            # else every row walked, lists' lengths read row by row (cheap where runs of rows share them)
            f.seek(start)
            buf = np.frombuffer(f.read(), np.uint8)
            at, layout = 0, []
            for name, count, props in elements:
                if all(c is None for _, c, *_ in props):
                    row = sum(q[0] for q in props)
                    if at + count * row > len(buf):
                        short = (name, count, min(count, (len(buf) - at) // row if row else 0), "", True)
                        break
                    layout.append([(at, row, count, [])])
                    at += count * row
                    continue
                runs, end = _ply_runs(buf, at, count, props, little)
                if runs is None:
                    short = (name, count, end, "", True)
                    break
                layout.append(runs)
                at = end
            if short is None:
                varying = any(len(r) > 1 for r in layout)
                return (little, elements, layout, buf) if varying and at == len(buf) else None
    if short is None:
        return None
    name, count, held, why, cut = short
    raise InputError(f"{what}: the file is {'cut short' if cut else 'damaged'}: its header promises "
                     f"{_ply_plural(name, count)}, the file holds {held}{why}; export or copy it again")


def check_ply(path: Path, what: str) -> None:
    """Refuses a PLY file cut short: fewer rows (ASCII) or bytes (binary) than its header promises, or an ASCII
    row with fewer numbers than the header's properties.

    trimesh reads an ASCII PLY line by line and keeps the rows it finds: a file cut short came in with the points
    it held and nothing said (a probe of bad input), and a binary file cut exactly after its vertices came in as a
    point cloud without its faces. A cheap comparison of the header with the body; trimesh stays the reader and
    judges everything else (what this cannot tell it leaves to trimesh). A binary file whose rows' lists differ in
    length (triangles and quads) is walked row by row: judged by its first row, as before, it was called cut
    short (its first face a quad) or left to trimesh, which cannot read it (a probe of studio input)."""
    _check_ply(path, what)


def _read_ply_lists(what: str, little: bool, elements, layout, buf: np.ndarray):
    """(vertices (N, 3), faces (M, 3) or None) of a binary PLY whose faces have different numbers of corners,
    each polygon split into a fan of triangles (as trimesh splits the quads of a file of quads), in the file's
    order; the other elements are skipped."""
    end = "<" if little else ">"
    V = F = None
    for (name, count, props), runs in zip(elements, layout):
        if name == "vertex":
            if any(q[1] is not None for q in props):
                raise InputError(f"{what}: its vertices hold lists, which cannot be read; export it again")
            dt = np.dtype([(q[2], end + _PLY_NP[q[3]]) for q in props])
            at = runs[0][0]
            rows = np.frombuffer(buf[at:at + count * dt.itemsize].tobytes(), dt)
            try:
                V = np.stack([rows[c] for c in "xyz"], 1)
            except (ValueError, KeyError):
                raise InputError(f"{what}: its vertices have no x, y, z; export it again") from None
        elif name == "face" and F is None:
            which = [i for i, q in enumerate(props) if q[1] is not None and q[2] in ("vertex_indices", "vertex_index")]
            if not which:
                continue
            j = [i for i, q in enumerate(props) if q[1] is not None].index(which[0])
            nbytes, _, _, kind, _ = props[which[0]]
            out = []
            for at, size, k, lists in runs:
                off, n = lists[j]
                if n < 3:
                    continue
                cnt = props[which[0]][1]
                block = buf[at:at + k * size].reshape(k, size)[:, off + cnt:off + cnt + n * nbytes]
                idx = np.frombuffer(np.ascontiguousarray(block).tobytes(), end + _PLY_NP[kind]).reshape(k, n)
                fan = np.stack([np.repeat(idx[:, :1], n - 2, 1), idx[:, 1:-1], idx[:, 2:]], 2).reshape(-1, 3)
                out.append(fan.astype(np.int64))
            F = np.concatenate(out) if out else None
    if V is None:
        raise InputError(f"{what}: the file holds no vertex element; export it again")
    return V, F


def natural_key(s: str):
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", s)]


def frame_gaps(names) -> str:
    """A note when the frames' numbers skip ('' when they do not): a capture that dropped frames (0041 then 0043)
    is still read as consecutive frames (SPEC 6: the natural order of the names), so its motion jumps there, and a
    user should know. The number is the last run of digits of each name's stem; names without one, numbers that
    do not rise, or fewer than 3 frames say nothing. A sequence numbered by a step (every other frame: 0, 2, 4)
    is not a gap: the step is the smallest rise; rises that are not whole steps (names by milliseconds, 33 and 34
    apart at 30 fps) say nothing either."""
    nums = []
    for n in names:
        digits = re.findall(r"\d+", str(n).rsplit(".", 1)[0])
        if not digits:
            return ""
        nums.append(int(digits[-1]))
    if len(nums) < 3:
        return ""
    d = np.diff(np.asarray(nums, np.int64))
    if (d <= 0).any():
        return ""
    step = int(d.min())
    ratio = d / step
    if (np.abs(ratio - np.round(ratio)) > 0.2).any():   # not whole steps: timestamps (33 and 34 ms apart), not frames
        return ""
    gaps = np.nonzero(np.round(ratio) >= 2)[0]
    if not len(gaps):
        return ""
    missing = int((np.round(ratio[gaps]) - 1).sum())
    after = ", ".join(str(names[i]) for i in gaps[:3]) + (" ..." if len(gaps) > 3 else "")
    return (f"source: the frame numbers skip {len(gaps)} time(s), {missing} frame(s) missing (after {after}): the "
            "scans are read as consecutive frames, so the motion jumps there")


# glTF extensions that hold or place a mesh's geometry where trimesh does not read it: a file that requires one
# came in as zeros (Draco, without the DracoPy package: "every face has zero area", or a source "0 units across")
# or without its instances. The value says what to do instead.
_GLB_UNREAD = {"KHR_draco_mesh_compression": "Draco-compressed",
               "EXT_meshopt_compression": "meshopt-compressed", "KHR_meshopt_compression": "meshopt-compressed",
               "EXT_mesh_gpu_instancing": "instanced (EXT_mesh_gpu_instancing)"}


def check_glb(path: Path, what: str) -> None:
    """Refuses a ``.glb`` that requires an extension trimesh cannot read the geometry of (:data:`_GLB_UNREAD`;
    Draco only where the DracoPy package is missing). The JSON chunk alone is read; a file it cannot tell is
    left to trimesh."""
    import importlib.util
    import json
    import struct
    try:
        with open(path, "rb") as f:
            head = f.read(20)
            if len(head) < 20 or head[:4] != b"glTF":
                return
            length, kind = struct.unpack("<II", head[12:20])
            if kind != 0x4E4F534A or length > 1 << 26:
                return
            doc = json.loads(f.read(length).decode("utf-8"))
    except (OSError, ValueError, UnicodeDecodeError):
        return
    need = [e for e in (doc.get("extensionsRequired") or []) if isinstance(e, str) and e in _GLB_UNREAD]
    if "KHR_draco_mesh_compression" in need and importlib.util.find_spec("DracoPy") is not None:
        need.remove("KHR_draco_mesh_compression")        # trimesh decodes it with DracoPy (not shipped)
    if need:
        raise InputError(f"{what}: the mesh is {_GLB_UNREAD[need[0]]} ({need[0]}), which this reader cannot "
                         "decode; export it without compression (Blender's glTF exporter: Data > Compression off)")


def load_points_file(path: Path, what: str | None = None):
    """(points (N, 3) float32, faces (M, 3) int64 or None) from a mesh or point-cloud file, vertex order kept.

    ``what`` names the file in messages (default: the path).
    """
    import logging

    import trimesh
    path = Path(path)
    what = what or str(path)
    if not path.exists():
        raise InputError(f"{what} does not exist")
    if path.is_dir():
        raise InputError(f"{what} is a folder; give one mesh or point-cloud file ({'/'.join(FORMATS)})")
    if path.suffix.lower() not in FORMATS:
        raise InputError(f"{what}: {path.suffix or 'no extension'} is not a supported format; "
                         f"give a {'/'.join(FORMATS)} file")
    if path.suffix.lower() == ".ply":
        lists = _check_ply(path, what)
        if lists is not None:                    # faces of different sizes: trimesh cannot read it
            V, faces = _read_ply_lists(what, *lists)
            V = check_points(V, what)
            return V, check_faces(faces, len(V), what)
    if path.suffix.lower() == ".glb":
        check_glb(path, what)
    log = logging.getLogger("trimesh")
    level = log.level
    log.setLevel(logging.CRITICAL)               # trimesh's own warnings would mix with ours
    try:
        with np.errstate(all="ignore"):
            g = trimesh.load(path, process=False, maintain_order=True)
    except Exception as e:
        raise InputError(f"{what}: cannot read it ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}); "
                         f"is it a valid {path.suffix} file?") from None
    finally:
        log.setLevel(level)
    if isinstance(g, trimesh.Scene):
        geoms = [m for m in (g.dump() if hasattr(g, "dump") else g.geometry.values()) if hasattr(m, "vertices")]
        if not geoms:
            raise InputError(f"{what}: the file holds no geometry")
        g = geoms[0] if len(geoms) == 1 else trimesh.util.concatenate(geoms)
    if not hasattr(g, "vertices"):
        raise InputError(f"{what}: the file holds no points (a {type(g).__name__})")
    V = check_points(g.vertices, what)
    faces = getattr(g, "faces", None)
    faces = check_faces(np.asarray(faces) if faces is not None else None, len(V), what)
    return V, faces


SCAN_POINTS = 8192      # at most this many points of a scan are read (the most --scan-points asks for)


def scan_points(V: np.ndarray, faces=None, n: int = SCAN_POINTS, seed: int = 0) -> np.ndarray:
    """The points (n, 3) float32 a scan frame is read as: a mesh's surface (faces of some area) as n area-weighted
    random samples, as SPEC 6's synthetic scans are drawn and SKR was trained on; a point cloud as its own points,
    at most n of them (a seeded random subset, which SKR's own subsample of 512 cannot tell from the whole).

    A mesh's vertices are where its exporter put them, not spread over its surface: the demo's target body has 28 %
    of its vertices on its head (6 % of its area) and 6 % on its legs (31 %); posed and read as a source by its
    vertices, its joints came out 12 cm from the same frames read as surface samples, and the same meshes with
    their vertices in another order 20 cm from each other (a probe of studio input). And a frame of 200,000
    vertices cost 115 ms in the stray-point rule and 2.4 MB a frame in the chunks read (1.2 GB peak for 300)."""
    V = np.asarray(V, np.float32)
    if faces is not None and len(faces):
        # by hand, not trimesh's sample (which target_samples uses, once a target): every frame of a source is read
        # so, twice, and on a 219,368-vertex mesh trimesh took 293 ms a frame against 32 (a scratch timing)
        with np.errstate(all="ignore"):
            c = V - np.median(V[::16], 0)          # about the body: float32 areas lose nothing far from the origin
            i, j, k = np.ascontiguousarray(np.asarray(faces).T)
            X, Y, Z = (np.ascontiguousarray(c[:, m]) for m in range(3))
            ux, uy, uz = X[j] - X[i], Y[j] - Y[i], Z[j] - Z[i]
            vx, vy, vz = X[k] - X[i], Y[k] - Y[i], Z[k] - Z[i]
            area = np.sqrt((uy * vz - uz * vy) ** 2 + (uz * vx - ux * vz) ** 2 + (ux * vy - uy * vx) ** 2)
            cum = np.cumsum(area, dtype=np.float64)    # (twice the areas: only their ratios count)
        if len(cum) and np.isfinite(cum[-1]) and cum[-1] > 0:
            rng = np.random.default_rng(seed)
            f = np.searchsorted(cum, rng.random(n) * cum[-1], side="right").clip(0, len(cum) - 1)
            u, v = rng.random((2, n, 1))
            flip = (u + v) > 1
            u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
            a, b, d = (V[faces[f, m]].astype(np.float64) for m in range(3))
            return (a + u * (b - a) + v * (d - a)).astype(np.float32)
    return subsample(V, n, seed)


def load_scan_file(path: Path, what: str | None = None, seed: int = 0) -> np.ndarray:
    """One scan frame's points (:func:`scan_points` of :func:`load_points_file`; ``seed``: the frame's index)."""
    V, faces = load_points_file(path, what)
    return check_points(scan_points(V, faces, SCAN_POINTS, seed), what or str(path))


def _hidden(name: str) -> bool:
    return name.startswith(".")                 # dotfiles and macOS's AppleDouble ._name


class Source:
    """A scan sequence read lazily: ``names`` (one per frame), ``len()``, ``chunks(size)`` of (N_t, 3) frames.

    ``skipped`` lists the files of a folder that were not read (hidden files, other formats); ``notes``
    says so in words.
    """

    def __init__(self, path: Path, names: list[str]):
        self.path, self.names, self.skipped, self.notes = path, names, [], []

    def __len__(self) -> int:
        return len(self.names)

    def chunks(self, size: int = 256):
        raise NotImplementedError


class FolderSource(Source):
    def __init__(self, path: Path):
        entries = sorted(path.iterdir(), key=lambda f: natural_key(f.name))
        hidden = [f.name for f in entries if _hidden(f.name)]
        files = [f for f in entries if not _hidden(f.name) and f.suffix.lower() in FORMATS and not f.is_dir()]
        other = [f.name for f in entries if not _hidden(f.name) and f not in files and not f.is_dir()]
        if not files:
            extra = f" (only hidden files: {', '.join(hidden[:3])})" if hidden else ""
            raise InputError(f"source folder {path} has no {'/'.join(FORMATS)} files{extra}")
        stems: dict = {}
        for f in files:
            stems.setdefault(f.stem.lower(), []).append(f.name)
        twice = [v for v in stems.values() if len(v) > 1]
        if twice:                   # each frame read twice over, the motion at half its speed, and nothing said
            more = f" (and {len(twice) - 1} more)" if len(twice) > 1 else ""
            raise InputError(f"source folder {path} holds the same frame in more than one format: "
                             f"{' and '.join(twice[0])}{more}; keep one format in the folder")
        super().__init__(path, [f.name for f in files])
        self.files = files
        self.skipped = hidden + other
        if hidden:
            self.notes.append(f"source: skipped {len(hidden)} hidden file(s) in {path.name}: "
                              f"{', '.join(hidden[:3])}{' ...' if len(hidden) > 3 else ''}")
        if other:
            self.notes.append(f"source: skipped {len(other)} file(s) of another format in {path.name}: "
                              f"{', '.join(other[:3])}{' ...' if len(other) > 3 else ''}")
        gaps = frame_gaps(self.names)
        if gaps:
            self.notes.append(gaps)

    def chunks(self, size: int = 256):
        for s in range(0, len(self.files), size):
            yield [load_scan_file(f, f.name, s + k) for k, f in enumerate(self.files[s:s + size])]


class NpzSource(Source):
    """``points`` (F, N, 3) of an ``.npz``, read straight from the archive member in chunks of frames."""

    def __init__(self, path: Path):
        self.label = path.name
        try:
            with zipfile.ZipFile(path) as z:
                members = z.namelist()
                if "points.npy" not in members:
                    have = ", ".join(m[:-4] for m in members if m.endswith(".npy")) or "nothing"
                    raise InputError(f"{path.name}: an .npz source needs a 'points' array (F, N, 3); it has {have}")
                with z.open("points.npy") as f:
                    shape, fortran, dtype = self._header(f)
        except InputError:
            raise
        except (zipfile.BadZipFile, OSError, ValueError, EOFError, SyntaxError, tokenize.TokenError) as e:
            # (a damaged header text raises the tokenizer's or the parser's own error from numpy's reader)
            with open(path, "rb") as fh:
                head = fh.read(2)
            kind = ("pickled data (never loaded)" if head[:1] == b"\x80" else "a damaged archive" if head == b"PK"
                    else "not a numpy .npz archive")
            raise InputError(f"{path.name}: cannot read it as an .npz ({kind}: {e}); give an .npz written by "
                             "numpy.savez with 'points' (F, N, 3)") from None
        if len(shape) != 3 or shape[2] != 3:
            raise InputError(f"{path.name}: 'points' must be (F, N, 3), got {shape}")
        if shape[0] == 0:
            raise InputError(f"{path.name}: 'points' holds no frames (shape {shape}); give at least 2")
        if dtype.hasobject or dtype.kind not in "fiu":
            raise InputError(f"{path.name}: 'points' must be numbers, got {dtype} (objects are never loaded)")
        super().__init__(path, [f"{path.name} frame {i}" for i in range(shape[0])])
        self.shape, self.fortran, self.dtype = shape, fortran, dtype

    @staticmethod
    def _header(f):
        version = np.lib.format.read_magic(f)
        read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        return read(f)

    def chunks(self, size: int = 256):
        try:
            yield from self._chunks(size)
        except zipfile.BadZipFile as e:          # a member's checksum found wrong at its end: the file is damaged
            raise InputError(f"{self.label}: the file is damaged ({e}); write it again") from None

    def _chunks(self, size: int):
        F, N, _ = self.shape
        with zipfile.ZipFile(self.path) as z, z.open("points.npy") as f:
            self._header(f)
            if self.fortran:                     # rare: no row order on disk, read it whole
                a = np.lib.format.read_array(z.open("points.npy"), allow_pickle=False)
                for s in range(0, F, size):
                    yield [subsample(np.asarray(p, np.float32), SCAN_POINTS, s + k)
                           for k, p in enumerate(a[s:s + size])]
                return
            row = N * 3 * self.dtype.itemsize
            for s in range(0, F, size):
                n = min(size, F - s)
                buf = f.read(n * row)
                if len(buf) < n * row:
                    raise InputError(f"{self.label}: the file is truncated at frame {s + len(buf) // row}")
                a = np.frombuffer(buf, self.dtype).reshape(n, N, 3)
                with np.errstate(all="ignore"):
                    yield [subsample(p, SCAN_POINTS, s + k).astype(np.float32) for k, p in enumerate(a)]


def open_source(path) -> Source:
    """A :class:`Source` for a folder of frames or an ``.npz``; checks the path, reads no points yet."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"source {path} does not exist")
    if path.is_dir():
        return FolderSource(path)
    if path.suffix.lower() == ".npz":
        return NpzSource(path)
    raise InputError(f"source {path}: give a folder of per-frame files ({'/'.join(FORMATS)}) or an .npz "
                     "with 'points' (F, N, 3)")


def load_source(path, progress=None) -> list[np.ndarray]:
    """The frames of a source as a list of checked (N_t, 3) float32 arrays.

    ``progress(i, n)``, if given, is called after each file is read.
    """
    src = open_source(path)
    out = []
    for chunk in src.chunks(64):
        for p in chunk:
            out.append(check_points(p, src.names[len(out)]))
            if progress:
                progress(len(out), len(src))
    return out
