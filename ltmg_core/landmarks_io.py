"""Reading and writing landmark files, chosen by extension.

Formats (each one point list per file):

* ``.csv`` - a header row and columns ``label,x,y,z`` (``name`` is accepted for ``label``; other
  columns are ignored; with a ``mesh`` column, rows can be filtered by mesh).
* ``.fcsv`` - 3D Slicer's markups fiducial CSV (legacy but still everywhere).
* ``.mrk.json`` - 3D Slicer's markups JSON.
* ``.pp`` - MeshLab's PickPoints XML.
* ``.tps`` - tpsDig's format with ``LM3=`` blocks (geomorph, MorphoJ); landmarks have no names
  there, so they are read as L1, L2, ... in their order (a missing one, NA, is skipped and its
  number kept), from the specimen whose ``ID=`` names the mesh, else the first.

For geometric morphometrics, every mesh's landmarks in one file (:func:`format_specimens`):
``.tps`` (tpsDig's LM3 blocks, read by geomorph's ``readland.tps`` and MorphoJ) and Morphologika
text (geomorph's ``read.morphologika``, MorphoJ). Both identify landmarks by their order only.

Slicer files state their coordinate system. Slicer reads mesh files as LPS, so a mesh's own
coordinates are LPS coordinates: we write LPS, and read RAS files by negating x and y.

Every reader raises :class:`~ltmg_core.errors.LandmarkFileError` (with the file name and the
problem) for anything it cannot use, never another exception. Writers are atomic: they write a
temporary file next to the destination and rename it, so a crash never leaves half a file.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from datetime import datetime

import numpy as np

from .errors import LandmarkFileError

LANDMARK_EXTENSIONS = (".csv", ".fcsv", ".mrk.json", ".pp", ".tps")
MAX_LANDMARK_FILE_BYTES = 64 * 1024 * 1024


@dataclass(frozen=True)
class NamedPoint:
    """A labelled 3D point.

    Attributes
    ----------
    label : str
    xyz : (3,) float
    """

    label: str
    xyz: tuple[float, float, float]


def landmark_format(path: str | os.PathLike) -> str:
    """The format of a landmark file from its name: "csv", "fcsv", "mrk.json", "pp" or "tps".

    Raises
    ------
    LandmarkFileError
        For any other extension.
    """
    name = os.path.basename(os.fspath(path)).lower()
    for ext in sorted(LANDMARK_EXTENSIONS, key=len, reverse=True):  # ".fcsv" before ".csv"
        if name.endswith(ext):
            return ext[1:]
    if name.endswith(".json"):
        return "mrk.json"
    raise LandmarkFileError(
        f"{os.path.basename(os.fspath(path))}: unknown landmark format (use {', '.join(LANDMARK_EXTENSIONS)})"
    )


def read_landmarks(path: str | os.PathLike, mesh: str | None = None) -> list[NamedPoint]:
    """Read a landmark file.

    Parameters
    ----------
    path : str or PathLike
    mesh : str, optional
        For CSV files with a ``mesh`` column: keep the rows of this mesh (matched on the full
        value or its file name); when absent, the rows of the first mesh listed.

    Returns
    -------
    list of NamedPoint
        At least one point, labels unique and non-empty, coordinates finite.

    Raises
    ------
    LandmarkFileError
    """
    path = os.fspath(path)
    name = os.path.basename(path)
    fmt = landmark_format(path)
    try:
        size = os.path.getsize(path)
        if size > MAX_LANDMARK_FILE_BYTES:
            raise LandmarkFileError(f"{name}: too large for a landmark file ({size} bytes)")
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as exc:
        raise LandmarkFileError(f"{name}: cannot be read ({exc.strerror or exc})") from None
    return parse_landmarks(data, fmt, name, mesh)


def parse_landmarks(data: bytes, fmt: str, name: str = "landmarks", mesh: str | None = None) -> list[NamedPoint]:
    """Parse the bytes of a landmark file of the given format (see :func:`read_landmarks`)."""
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise LandmarkFileError(f"{name}: not a text file (invalid UTF-8)") from None
    if not text.strip():
        raise LandmarkFileError(f"{name}: the file is empty")
    parsers = {"csv": _parse_csv, "fcsv": _parse_fcsv, "mrk.json": _parse_mrk_json, "pp": _parse_pp,
               "tps": _parse_tps}
    try:
        points = parsers[fmt](text, name, mesh)
    except LandmarkFileError:
        raise
    except (ValueError, TypeError, KeyError, IndexError, AttributeError, RecursionError, csv.Error) as exc:
        raise LandmarkFileError(f"{name}: malformed {fmt} file ({exc.__class__.__name__})") from None
    return _validated(points, name)


def _validated(points: list[NamedPoint], name: str) -> list[NamedPoint]:
    if not points:
        raise LandmarkFileError(f"{name}: no landmarks in the file")
    seen: set[str] = set()
    for p in points:
        if not p.label:
            raise LandmarkFileError(f"{name}: a landmark has an empty label")
        if p.label in seen:
            raise LandmarkFileError(f"{name}: the label '{p.label}' appears twice")
        seen.add(p.label)
        if not all(math.isfinite(c) for c in p.xyz):
            raise LandmarkFileError(f"{name}: landmark '{p.label}' has a non-finite coordinate")
    return points


def _number(value: str, name: str, where: str) -> float:
    try:
        x = float(str(value).strip())
    except ValueError:
        raise LandmarkFileError(f"{name}: {where}: '{str(value)[:40]}' is not a number") from None
    if not math.isfinite(x):
        raise LandmarkFileError(f"{name}: {where}: coordinate is not finite")
    return x


def _parse_csv(text: str, name: str, mesh: str | None) -> list[NamedPoint]:
    rows = [r for r in csv.reader(io.StringIO(text)) if any(c.strip() for c in r)]
    if not rows:
        raise LandmarkFileError(f"{name}: the file is empty")
    header = [h.strip().lower() for h in rows[0]]
    label_col = next((header.index(h) for h in ("label", "name") if h in header), None)
    missing = [c for c in ("x", "y", "z") if c not in header]
    if label_col is None or missing:
        need = ["label"] if label_col is None else []
        raise LandmarkFileError(f"{name}: the header lacks the column(s) {', '.join(need + missing)}")
    ix, iy, iz = header.index("x"), header.index("y"), header.index("z")
    im = header.index("mesh") if "mesh" in header else None
    body = rows[1:]
    if im is not None and body:
        meshes = [r[im].strip() if len(r) > im else "" for r in body]
        wanted = None
        if mesh is not None:
            wanted = next((m for m in meshes if m == mesh or os.path.basename(m) == os.path.basename(mesh)), None)
        if wanted is None:
            wanted = meshes[0]
        body = [r for r, m in zip(body, meshes, strict=True) if m == wanted]
    points = []
    width = max(label_col, ix, iy, iz) + 1
    for k, r in enumerate(body, start=2):
        if len(r) < width:
            raise LandmarkFileError(f"{name}: line {k}: expected at least {width} columns")
        if r[ix].strip() == "" and r[iy].strip() == "" and r[iz].strip() == "":
            continue  # a landmark that could not be transferred: no coordinates
        xyz = tuple(_number(r[c], name, f"line {k}") for c in (ix, iy, iz))
        points.append(NamedPoint(r[label_col].strip(), xyz))
    return points


def _parse_tps(text: str, name: str, mesh: str | None) -> list[NamedPoint]:
    lines = text.splitlines()
    blocks = []  # [specimen id, [(line number, fields)], scale] per LM3= block
    k = 0
    while k < len(lines):
        head = lines[k].strip()
        k += 1
        key, _, value = head.partition("=")
        key = key.strip().upper()
        if key == "LM":
            raise LandmarkFileError(f"{name}: line {k}: two-dimensional landmarks (LM=); a mesh needs LM3=")
        if key == "LM3":
            n = int(_number(value, name, f"line {k}"))
            if n < 0:
                raise LandmarkFileError(f"{name}: line {k}: LM3={n}")
            rows = [(k + 1 + j, lines[k + j].split()) for j in range(min(n, len(lines) - k))]
            if len(rows) < n:
                raise LandmarkFileError(f"{name}: line {k}: LM3={n} but the file ends after {len(rows)} points")
            blocks.append([None, rows, 1.0])
            k += n
        elif key in ("ID", "IMAGE") and blocks and (key == "ID" or blocks[-1][0] is None):
            blocks[-1][0] = value.strip()
        elif key == "SCALE" and blocks:
            blocks[-1][2] = _number(value, name, f"line {k}")
    if not blocks:
        raise LandmarkFileError(f"{name}: no LM3= block")
    chosen = blocks[0]
    if mesh is not None:
        wanted = {os.path.basename(mesh), os.path.splitext(os.path.basename(mesh))[0]}
        chosen = next((b for b in blocks if b[0] is not None and {b[0], os.path.splitext(b[0])[0]} & wanted), chosen)
    _, rows, scale = chosen
    points = []
    for j, (line, fields) in enumerate(rows, start=1):
        if len(fields) < 3:
            raise LandmarkFileError(f"{name}: line {line}: expected three coordinates")
        if any(f.upper() == "NA" for f in fields[:3]):
            continue  # missing on this specimen
        xyz = tuple(scale * _number(f, name, f"line {line}") for f in fields[:3])
        points.append(NamedPoint(f"L{j}", xyz))
    return points


def _ras_to_lps(xyz):
    return (-xyz[0], -xyz[1], xyz[2])


def _parse_fcsv(text: str, name: str, mesh: str | None) -> list[NamedPoint]:
    lines = text.splitlines()
    columns = ["id", "x", "y", "z", "ow", "ox", "oy", "oz", "vis", "sel", "lock", "label", "desc",
               "associatedNodeID"]
    ras = False
    for line in lines:
        s = line.strip()
        if not s.startswith("#"):
            continue
        body = s.lstrip("#").strip()
        low = body.lower()
        if low.startswith("coordinatesystem"):
            value = body.split("=", 1)[1].strip().upper() if "=" in body else ""
            ras = value in ("RAS", "0")
        elif low.startswith("columns"):
            if "=" not in body:
                raise LandmarkFileError(f"{name}: malformed '# columns' line")
            columns = [c.strip() for c in body.split("=", 1)[1].split(",")]
    lower = [c.lower() for c in columns]
    for c in ("x", "y", "z"):
        if c not in lower:
            raise LandmarkFileError(f"{name}: the columns line lacks '{c}'")
    ix, iy, iz = lower.index("x"), lower.index("y"), lower.index("z")
    il = lower.index("label") if "label" in lower else None
    points = []
    data_lines = [(k, ln) for k, ln in enumerate(lines, start=1) if ln.strip() and not ln.strip().startswith("#")]
    for n, (k, line) in enumerate(data_lines, start=1):
        r = next(csv.reader([line]))
        if len(r) <= max(ix, iy, iz):
            raise LandmarkFileError(f"{name}: line {k}: too few fields")
        xyz = tuple(_number(r[c], name, f"line {k}") for c in (ix, iy, iz))
        if ras:
            xyz = _ras_to_lps(xyz)
        label = r[il].strip() if il is not None and len(r) > il and r[il].strip() else f"F-{n}"
        points.append(NamedPoint(label, xyz))
    return points


def _parse_mrk_json(text: str, name: str, mesh: str | None) -> list[NamedPoint]:
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise LandmarkFileError(f"{name}: not valid JSON (line {exc.lineno})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("markups"), list) or not doc["markups"]:
        raise LandmarkFileError(f"{name}: no 'markups' list (not a Slicer markups file)")
    markup = doc["markups"][0]
    if not isinstance(markup, dict):
        raise LandmarkFileError(f"{name}: malformed markup")
    ras = str(markup.get("coordinateSystem", "LPS")).upper() == "RAS"
    cps = markup.get("controlPoints", [])
    if not isinstance(cps, list):
        raise LandmarkFileError(f"{name}: 'controlPoints' is not a list")
    points = []
    for n, cp in enumerate(cps, start=1):
        if not isinstance(cp, dict):
            raise LandmarkFileError(f"{name}: control point {n} is not an object")
        if cp.get("positionStatus", "defined") not in ("defined", "preview"):
            continue  # "missing" or "undefined": the point has no position
        pos = cp.get("position")
        if not isinstance(pos, list) or len(pos) != 3 or not all(
            isinstance(c, int | float) and not isinstance(c, bool) for c in pos
        ):
            raise LandmarkFileError(f"{name}: control point {n} has no valid 'position'")
        xyz = tuple(float(c) for c in pos)
        if not all(math.isfinite(c) for c in xyz):
            raise LandmarkFileError(f"{name}: control point {n} has a non-finite coordinate")
        if ras:
            xyz = _ras_to_lps(xyz)
        label = cp.get("label")
        label = str(label).strip() if label is not None and str(label).strip() else f"F-{n}"
        points.append(NamedPoint(label, xyz))
    return points


def _parse_pp(text: str, name: str, mesh: str | None) -> list[NamedPoint]:
    if "<!ENTITY" in text:
        raise LandmarkFileError(f"{name}: XML entities are not allowed in a PickPoints file")
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise LandmarkFileError(f"{name}: not valid XML ({exc})") from None
    if root.tag != "PickedPoints":
        raise LandmarkFileError(f"{name}: not a MeshLab PickedPoints file (root is <{root.tag}>)")
    points = []
    for n, el in enumerate(root.iter("point"), start=1):
        if el.get("active", "1") == "0":
            continue
        try:
            xyz = tuple(_number(el.attrib[c], name, f"point {n}") for c in ("x", "y", "z"))
        except KeyError:
            raise LandmarkFileError(f"{name}: point {n} lacks x, y or z") from None
        label = (el.get("name") or "").strip() or f"P{n}"
        points.append(NamedPoint(label, xyz))
    return points


# -- writing ---------------------------------------------------------------------------------


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write a text file atomically (temporary file in the same folder, then rename)."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=os.path.basename(path), dir=folder)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def format_landmarks(points: Sequence[NamedPoint], fmt: str, mesh_name: str = "") -> str:
    """The text of a landmark file (see :func:`write_landmarks`)."""
    if fmt == "csv":
        out = io.StringIO()
        w = csv.writer(out, lineterminator="\n")
        w.writerow(["label", "x", "y", "z"])
        for p in points:
            w.writerow([p.label, *map(_num, p.xyz)])
        return out.getvalue()
    if fmt == "fcsv":
        out = io.StringIO()
        out.write("# Markups fiducial file version = 4.13\n# CoordinateSystem = LPS\n")
        out.write("# columns = id,x,y,z,ow,ox,oy,oz,vis,sel,lock,label,desc,associatedNodeID\n")
        w = csv.writer(out, lineterminator="\n")
        for k, p in enumerate(points):
            w.writerow([str(k), *map(_num, p.xyz), 0, 0, 0, 1, 1, 1, 0, p.label, "", ""])
        return out.getvalue()
    if fmt == "mrk.json":
        doc = {
            "@schema": "https://raw.githubusercontent.com/slicer/slicer/master/Modules/Loadable/Markups/"
            "Resources/Schema/markups-schema-v1.0.3.json#",
            "markups": [
                {
                    "type": "Fiducial",
                    "coordinateSystem": "LPS",
                    "coordinateUnits": "mm",
                    "locked": False,
                    "labelFormat": "%N-%d",
                    "controlPoints": [
                        {
                            "id": str(k + 1),
                            "label": p.label,
                            "description": "",
                            "associatedNodeID": "",
                            "position": [float(c) for c in p.xyz],
                            "orientation": [-1.0, -0.0, -0.0, -0.0, -1.0, -0.0, 0.0, 0.0, 1.0],
                            "selected": True,
                            "locked": False,
                            "visibility": True,
                            "positionStatus": "defined",
                        }
                        for k, p in enumerate(points)
                    ],
                    "measurements": [],
                }
            ],
        }
        return json.dumps(doc, indent=2) + "\n"
    if fmt == "pp":
        root = ET.Element("PickedPoints")
        doc = ET.SubElement(root, "DocumentData")
        now = datetime.now()
        ET.SubElement(doc, "DateTime", time=now.strftime("%H:%M:%S"), date=now.strftime("%Y-%m-%d"))
        ET.SubElement(doc, "User", name="ltmg")
        ET.SubElement(doc, "DataFileName", name=os.path.basename(mesh_name))
        ET.SubElement(doc, "templateName", name="")
        for p in points:
            x, y, z = map(_num, p.xyz)
            ET.SubElement(root, "point", x=x, y=y, z=z, active="1", name=p.label)
        ET.indent(root, space=" ")
        return "<!DOCTYPE PickedPoints>\n" + ET.tostring(root, encoding="unicode") + "\n"
    if fmt == "tps":
        return format_specimens([(os.path.splitext(os.path.basename(mesh_name))[0] or "mesh",
                                  [p.xyz for p in points])], "tps")
    raise LandmarkFileError(f"unknown landmark format '{fmt}'")


def write_landmarks(path: str | os.PathLike, points: Sequence[NamedPoint], mesh_name: str = "") -> None:
    """Write one mesh's landmarks in the format given by the file extension (atomically).

    Parameters
    ----------
    path : str or PathLike
    points : sequence of NamedPoint
    mesh_name : str
        Stored where the format has a place for it (MeshLab's DataFileName).
    """
    atomic_write_text(path, format_landmarks(points, landmark_format(path), mesh_name))


def _num(x: float) -> str:
    return repr(float(x))


def format_specimens(specimens: Sequence[tuple[str, Sequence[Sequence[float] | None]]], fmt: str) -> str:
    """Several meshes' landmarks in one file, in the formats of geometric morphometrics software.

    Parameters
    ----------
    specimens : sequence of (name, points)
        Each mesh's name and its landmarks in one order shared by all: (3,) coordinates, or None
        where the landmark is missing (written as NA, which geomorph reads as missing).
    fmt : {"tps", "morphologika"}

    Returns
    -------
    str
    """
    counts = {len(points) for _, points in specimens}
    if len(counts) > 1:
        raise ValueError("every specimen needs the same landmarks")
    n = counts.pop() if counts else 0

    def rows(points):
        return ["NA NA NA" if q is None else " ".join(_num(c) for c in q) for q in points]

    lines: list[str] = []
    if fmt == "tps":
        for name, points in specimens:
            lines += [f"LM3={n}", *rows(points), f"ID={name}"]
    elif fmt == "morphologika":
        lines += ["[individuals]", str(len(specimens)), "[landmarks]", str(n), "[dimensions]", "3", "[names]"]
        lines += [name for name, _ in specimens]
        lines.append("[rawpoints]")
        for name, points in specimens:
            lines += [f"'#{name}", *rows(points)]
    else:
        raise ValueError(f"unknown specimen format '{fmt}'")
    return "\n".join(lines) + "\n"


TRANSFER_COLUMNS = ("target", "label", "x", "y", "z", "face", "b0", "b1", "b2", "confidence", "rank", "status",
                    "part")
EXPORT_COLUMNS = ("mesh", "label", "x", "y", "z", "face", "b0", "b1", "b2", "confidence", "part")


def format_rows(columns: Sequence[str], rows: Iterable[dict]) -> str:
    """CSV text with a header and one row per dict (missing keys are empty; floats in full)."""
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(columns)
    for row in rows:
        vals = []
        for c in columns:
            v = row.get(c, "")
            if isinstance(v, float | np.floating):
                v = "" if not np.isfinite(v) else repr(float(v))
            vals.append(v)
        w.writerow(vals)
    return out.getvalue()
