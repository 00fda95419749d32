"""Readers for the real meshes in ../shared/scenes (OBJ, ASCII/binary PLY, gzipped or not), into numpy."""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np


def load_mesh(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """positions float32 [V,3], triangles uint32 [T,3] (polygons fan-triangulated)."""
    path = Path(path)
    name = path.name.lower().removesuffix(".gz")
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rb") as f:
        data = f.read()
    if name.endswith(".obj"):
        return _parse_obj(data.decode("utf-8", "replace"))
    if name.endswith(".ply"):
        return _parse_ply(data)
    raise ValueError(f"{path}: unsupported mesh format (OBJ and PLY are read)")


def _fan(polygons: list[list[int]]) -> np.ndarray:
    tris = [(p[0], p[i], p[i + 1]) for p in polygons for i in range(1, len(p) - 1)]
    return np.array(tris, np.uint32).reshape(-1, 3)


def _parse_obj(text: str) -> tuple[np.ndarray, np.ndarray]:
    positions, polygons = [], []
    for line in text.splitlines():
        if line.startswith("v "):
            positions.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("f "):
            idx = [int(tok.split("/")[0]) for tok in line.split()[1:]]
            polygons.append([i - 1 if i > 0 else len(positions) + i for i in idx])
    return np.array(positions, np.float32), _fan(polygons)


def _parse_ply(data: bytes) -> tuple[np.ndarray, np.ndarray]:
    end = data.index(b"end_header") + len(b"end_header")
    end = data.index(b"\n", end) + 1
    header = data[:end].decode("ascii").splitlines()
    fmt = next(l.split()[1] for l in header if l.startswith("format"))
    elements, current = [], None
    for line in header:
        parts = line.split()
        if parts[:1] == ["element"]:
            current = [parts[1], int(parts[2]), []]
            elements.append(current)
        elif parts[:1] == ["property"]:
            current[2].append(parts[1:])
    body = data[end:]
    if fmt == "ascii":
        return _ply_ascii(body.decode("ascii").split(), elements)
    if fmt != "binary_little_endian":
        raise ValueError(f"PLY format {fmt} is not supported")
    return _ply_binary(body, elements)


_PLY_TYPES = {"float": "<f4", "float32": "<f4", "double": "<f8", "uchar": "u1", "uint8": "u1", "char": "i1",
              "int": "<i4", "int32": "<i4", "uint": "<u4", "uint32": "<u4", "short": "<i2", "ushort": "<u2"}


def _ply_ascii(tokens: list[str], elements) -> tuple[np.ndarray, np.ndarray]:
    pos = 0
    positions = triangles = None
    for name, count, props in elements:
        if name == "vertex":
            width = len(props)
            block = np.array(tokens[pos:pos + count * width], np.float64).reshape(count, width)
            pos += count * width
            names = [p[-1] for p in props]
            positions = block[:, [names.index(a) for a in "xyz"]].astype(np.float32)
        elif name == "face":
            polys = []
            for _ in range(count):
                k = int(tokens[pos])
                polys.append([int(x) for x in tokens[pos + 1:pos + 1 + k]])
                pos += 1 + k + (len(props) - 1)
            triangles = _fan(polys)
        else:
            pos += count * len(props)
    return positions, triangles


def _ply_binary(body: bytes, elements) -> tuple[np.ndarray, np.ndarray]:
    offset = 0
    positions = triangles = None
    for name, count, props in elements:
        if name == "vertex":
            dtype = np.dtype([(p[-1], _PLY_TYPES[p[0]]) for p in props])
            v = np.frombuffer(body, dtype, count, offset)
            offset += dtype.itemsize * count
            positions = np.stack([v["x"], v["y"], v["z"]], 1).astype(np.float32)
        elif name == "face":
            _, count_type, index_type, _ = props[0]
            ct, it = np.dtype(_PLY_TYPES[count_type]), np.dtype(_PLY_TYPES[index_type])
            first = int(np.frombuffer(body, ct, 1, offset)[0])
            row = np.dtype([("n", ct), ("i", it, (first,))])
            rows = np.frombuffer(body, row, count, offset)
            if (rows["n"] == first).all():
                offset += row.itemsize * count
                triangles = _fan(rows["i"].tolist()) if first != 3 else rows["i"].astype(np.uint32)
            else:
                raise ValueError("PLY faces of mixed sizes in binary files are not supported")
    return positions, triangles
