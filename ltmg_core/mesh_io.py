"""Readers for OBJ, OFF, PLY (ASCII and binary) and STL (ASCII and binary).

Written here rather than taken from potpourri3d or meshio because those either read ``nan`` in a
text file as a silently wrong number or cannot read polygons: a mesh tool must refuse bad input
loudly (with the file and line) and accept every polygon mesh users have. Each reader returns the
raw vertex array and the polygons (a list, or an (m, 3) array); :func:`ltmg_core.mesh.clean_mesh`
does the rest. OBJ and OFF files of plain triangles, the common case, are read in bulk (a 320k
vertex OBJ in 0.8 s instead of 3.1 s); anything else goes through the line-by-line readers.
"""

from __future__ import annotations

import re
import struct

import numpy as np

from .errors import MeshError

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


def read_polygons(path: str, ext: str) -> tuple[np.ndarray, list | np.ndarray]:
    """(V, polygons) of a mesh file; polygons is an (m, 3) array or a list of index lists."""
    with open(path, "rb") as fh:
        data = fh.read()
    if ext == ".obj":
        return _read_obj(_text(data))
    if ext == ".off":
        return _read_off(_text(data))
    if ext == ".ply":
        return _read_ply(data)
    if ext == ".stl":
        return _read_stl(data)
    raise MeshError(f"unsupported mesh format '{ext}'")


def _text(data: bytes) -> str:
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        try:
            return data.decode("latin-1")
        except UnicodeDecodeError:  # pragma: no cover - latin-1 decodes anything
            raise MeshError("not a text file") from None


def _floats(tokens, lineno: int) -> list[float]:
    try:
        return [float(t) for t in tokens]
    except ValueError:
        raise MeshError(f"line {lineno}: '{' '.join(tokens)[:60]}' is not a list of numbers") from None


def _read_obj(text: str):
    fast = _read_obj_triangles(text)
    if fast is not None:
        return fast
    verts: list[list[float]] = []
    faces: list[list[int]] = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line or line[0] not in "vf":
            continue
        parts = line.split()
        if not parts:
            continue
        tag = parts[0]
        if tag == "v":
            if len(parts) < 4:
                raise MeshError(f"line {lineno}: a vertex needs three coordinates")
            verts.append(_floats(parts[1:4], lineno))
        elif tag == "f":
            if len(parts) < 4:
                raise MeshError(f"line {lineno}: a face needs at least three corners")
            poly = []
            n = len(verts)
            for tok in parts[1:]:
                head = tok.split("/", 1)[0]
                try:
                    i = int(head)
                except ValueError:
                    raise MeshError(f"line {lineno}: '{tok}' is not a vertex index") from None
                if i == 0:
                    raise MeshError(f"line {lineno}: OBJ indices start at 1")
                poly.append(i - 1 if i > 0 else n + i)
            faces.append(poly)
    if not verts:
        raise MeshError("no vertices ('v' lines) found: not an OBJ mesh")
    return np.array(verts, dtype=float), faces


def _fields_after(text: str, tag: str) -> list[str] | None:
    """The three fields after ``tag`` on every line that starts with it, in order (3 n strings);
    None when some such line has another number of fields."""
    lines = re.findall(rf"^{tag} .*", text, re.MULTILINE)
    joined = " ".join(lines)
    if tag == "f" and "/" in joined:
        joined = re.sub(r"/\S*", "", joined)  # texture and normal indices
    tokens = joined.split()
    if len(tokens) != 4 * len(lines) or tokens[::4].count(tag) != len(lines):
        return None
    del tokens[::4]
    return tokens


def _numbers(tokens: list[str], kind: type, width: int) -> np.ndarray:
    """Parsed as the line-by-line readers parse them (``float`` / ``int``), (n, width)."""
    dtype = np.float64 if kind is float else np.int64
    return np.fromiter(map(kind, tokens), dtype=dtype, count=len(tokens)).reshape(-1, width)


def _read_obj_triangles(text: str):
    """The common case in bulk: 'v x y z' and 'f a b c' lines with positive indices (the loop of
    :func:`_read_obj` takes 10 s per million vertices). None when the file is anything else, so
    that the loop reads it (and names the line of any error)."""
    if re.search(r"^[vf]\t", text, re.MULTILINE):
        return None
    coords, corners = _fields_after(text, "v"), _fields_after(text, "f")
    if coords is None or len(coords) == 0 or corners is None:
        return None
    try:
        V = _numbers(coords, float, 3)
        F = _numbers(corners, int, 3) - 1
    except ValueError:
        return None
    if np.any(F < 0):  # 0 (an error) or relative indices: the loop handles them
        return None
    return V, F


def _read_off_triangles(text: str):
    """The common case in bulk: an 'OFF' file without comments or colours whose faces are all
    triangles; None otherwise (the line-by-line reader then takes it)."""
    if "#" in text:
        return None
    tokens = text.split()
    if len(tokens) < 4 or tokens[0] != "OFF":
        return None
    try:
        nv, nf = int(tokens[1]), int(tokens[2])
    except ValueError:
        return None
    start = 4
    if nv < 0 or nf < 0 or len(tokens) != start + 3 * nv + 4 * nf:
        return None
    faces = tokens[start + 3 * nv :]
    if faces[::4].count("3") != nf:
        return None
    del faces[::4]
    try:
        V = _numbers(tokens[start : start + 3 * nv], float, 3)
        F = _numbers(faces, int, 3)
    except ValueError:
        return None
    return V, F


def _read_off(text: str):
    fast = _read_off_triangles(text)
    if fast is not None:
        return fast
    lines = []
    for raw in text.splitlines():
        s = raw.split("#", 1)[0].strip()
        if s:
            lines.append(s)
    if not lines:
        raise MeshError("the file is empty")
    head = lines[0].split()
    if not head[0].upper().endswith("OFF"):
        raise MeshError("no OFF header")
    has_color = "C" in head[0].upper()[:-3]
    rest = head[1:]
    k = 1
    if not rest:
        if len(lines) < 2:
            raise MeshError("ran out of lines while reading the OFF counts")
        rest = lines[1].split()
        k = 2
    try:
        nv, nf = int(rest[0]), int(rest[1])
    except (ValueError, IndexError):
        raise MeshError("malformed OFF counts line") from None
    if nv < 0 or nf < 0 or k + nv + nf > len(lines):
        raise MeshError(f"the OFF header announces {nv} vertices and {nf} faces but the file is shorter")
    V = np.empty((nv, 3))
    for i in range(nv):
        parts = lines[k + i].split()
        if len(parts) < 3:
            raise MeshError(f"vertex {i}: needs three coordinates")
        V[i] = _floats(parts[:3], k + i + 1)
    del has_color  # per-vertex colours and normals follow the coordinates and are ignored
    faces = []
    base = k + nv
    for j in range(nf):
        parts = lines[base + j].split()
        try:
            c = int(parts[0])
            poly = [int(t) for t in parts[1 : 1 + c]]
        except (ValueError, IndexError):
            raise MeshError(f"face {j}: malformed") from None
        if len(poly) != c:
            raise MeshError(f"face {j}: announces {c} corners but lists {len(poly)}")
        faces.append(poly)
    return V, faces


def _read_ply(data: bytes):
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise MeshError("no PLY header")
    nl = data.find(b"\n", end)
    header = data[:end].decode("latin-1").splitlines()
    body = data[nl + 1 :] if nl >= 0 else b""
    fmt = None
    elements: list[dict] = []
    for line in header[1:]:
        p = line.split()
        if not p or p[0] in ("comment", "obj_info"):
            continue
        if p[0] == "format":
            fmt = p[1] if len(p) > 1 else None
        elif p[0] == "element":
            try:
                elements.append({"name": p[1], "count": int(p[2]), "props": []})
            except (IndexError, ValueError):
                raise MeshError(f"malformed PLY line '{line}'") from None
        elif p[0] == "property":
            if not elements:
                raise MeshError("PLY property before any element")
            if len(p) >= 5 and p[1] == "list":
                if p[2] not in _PLY_TYPES or p[3] not in _PLY_TYPES:
                    raise MeshError(f"unknown PLY type in '{line}'")
                elements[-1]["props"].append(("list", p[4], _PLY_TYPES[p[2]], _PLY_TYPES[p[3]]))
            elif len(p) >= 3 and p[1] in _PLY_TYPES:
                elements[-1]["props"].append(("scalar", p[2], _PLY_TYPES[p[1]], None))
            else:
                raise MeshError(f"unknown PLY property '{line}'")
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise MeshError(f"unknown PLY format '{fmt}'")
    if fmt == "ascii":
        return _ply_ascii(body.decode("latin-1"), elements)
    return _ply_binary(body, elements, "<" if fmt == "binary_little_endian" else ">")


def _ply_vertex_faces(elements, values):
    V, faces = None, []
    for el, val in zip(elements, values, strict=True):
        if el["name"] == "vertex":
            names = [p[1] for p in el["props"]]
            if not all(c in names for c in ("x", "y", "z")):
                raise MeshError("PLY vertices lack x, y or z")
            V = np.stack([np.asarray(val[c], dtype=float) for c in ("x", "y", "z")], axis=1)
        elif el["name"] == "face":
            key = next((p[1] for p in el["props"] if p[0] == "list" and p[1] in ("vertex_indices", "vertex_index")),
                       None)
            if key is None:
                raise MeshError("PLY faces lack vertex_indices")
            faces = val[key]
    if V is None:
        raise MeshError("no vertex element in the PLY file")
    return V, faces


def _ply_ascii(text: str, elements):
    tokens = text.split()
    pos = 0
    values = []
    for el in elements:
        cols: dict[str, list] = {p[1]: [] for p in el["props"]}
        for _ in range(el["count"]):
            for kind, name, _t1, _t2 in el["props"]:
                if kind == "scalar":
                    cols[name].append(float(tokens[pos]) if pos < len(tokens) else _short())
                    pos += 1
                else:
                    if pos >= len(tokens):
                        _short()
                    c = int(tokens[pos])
                    if c < 0 or pos + 1 + c > len(tokens):
                        _short()
                    cols[name].append([int(float(t)) for t in tokens[pos + 1 : pos + 1 + c]])
                    pos += 1 + c
        values.append(cols)
    return _ply_vertex_faces(elements, values)


def _short():
    raise MeshError("the PLY file ends before the data its header announces")


def _ply_binary(body: bytes, elements, endian: str):
    pos = 0
    values = []
    for el in elements:
        props = el["props"]
        n = el["count"]
        if all(p[0] == "scalar" for p in props):
            dt = np.dtype([(p[1], endian + p[2]) for p in props])
            if pos + n * dt.itemsize > len(body):
                _short()
            arr = np.frombuffer(body, dtype=dt, count=n, offset=pos)
            pos += n * dt.itemsize
            values.append({p[1]: arr[p[1]] for p in props})
            continue
        if len(props) == 1 and props[0][0] == "list":
            _, name, tc, ti = props[0]
            csize, isize = np.dtype(tc).itemsize, np.dtype(ti).itemsize
            # Fast path: every face a triangle.
            rec = csize + 3 * isize
            if n and pos + n * rec <= len(body):
                dt = np.dtype([("c", endian + tc), ("i", endian + ti, (3,))])
                arr = np.frombuffer(body, dtype=dt, count=n, offset=pos)
                if np.all(arr["c"] == 3):
                    pos += n * rec
                    values.append({name: arr["i"].astype(np.int64)})
                    continue
        cols: dict[str, list] = {p[1]: [] for p in props}
        for _ in range(n):
            for kind, name, t1, t2 in props:
                if kind == "scalar":
                    size = np.dtype(t1).itemsize
                    if pos + size > len(body):
                        _short()
                    cols[name].append(np.frombuffer(body, endian + t1, 1, pos)[0])
                    pos += size
                else:
                    csize = np.dtype(t1).itemsize
                    if pos + csize > len(body):
                        _short()
                    c = int(np.frombuffer(body, endian + t1, 1, pos)[0])
                    pos += csize
                    isize = np.dtype(t2).itemsize
                    if c < 0 or pos + c * isize > len(body):
                        _short()
                    cols[name].append(np.frombuffer(body, endian + t2, c, pos).astype(np.int64).tolist())
                    pos += c * isize
        values.append(cols)
    return _ply_vertex_faces(elements, values)


def _read_stl(data: bytes):
    if len(data) >= 84:
        (n,) = struct.unpack("<I", data[80:84])
        if len(data) == 84 + 50 * n:
            dt = np.dtype([("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("a", "<u2")])
            arr = np.frombuffer(data, dtype=dt, count=n, offset=84)
            V = arr["v"].reshape(-1, 3).astype(float)
            return V, np.arange(3 * n).reshape(n, 3)
    text = _text(data)
    if not text.lstrip().lower().startswith("solid"):
        raise MeshError("neither a binary STL (size does not match its count) nor an ASCII one")
    verts = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        p = line.split()
        if p and p[0] == "vertex":
            if len(p) < 4:
                raise MeshError(f"line {lineno}: a vertex needs three coordinates")
            verts.append(_floats(p[1:4], lineno))
    if len(verts) % 3:
        raise MeshError("ASCII STL with a vertex count that is not a multiple of three")
    V = np.array(verts, dtype=float).reshape(-1, 3)
    return V, np.arange(len(V)).reshape(-1, 3)
