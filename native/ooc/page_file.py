"""Paged meshes on disk: one file a mesh, read back memory-mapped, so a scene larger than host memory pages from
the file and only the pages rays ask for are read.

Layout: ``MAGIC``, an 8-byte little-endian header length, a JSON header (array names, dtypes, shapes, offsets,
each page's CRC-32), then the arrays' bytes, each 64-byte aligned. A page's checksum is verified when it is
read for an upload (``PageCache.upload`` calls ``verify``), so a corrupt file is named with the page at fault
instead of feeding garbage to the GPU; a truncated or foreign file fails when opened.
"""

from __future__ import annotations

import json
import zlib
from pathlib import Path

import numpy as np

from ..errors import SceneError
from .pages import PagedMesh

MAGIC = b"LANTERN-PAGES-3\n"  # (2: pages may store no ids, ``ID_IMPLICIT``; 3: a four-wide top tree)
ARRAYS = ("pages", "top_children", "top_lo", "top_hi", "positions")
OPTIONAL = ("triangle_order",)  # saved where the paged mesh has it
ALIGN = 64


def page_checksums(pages: np.ndarray) -> list[int]:
    return [zlib.crc32(np.ascontiguousarray(p).tobytes()) for p in pages]


def save_pages(paged: PagedMesh, path: Path) -> None:
    """Write ``paged`` to ``path`` (through a temporary file, renamed once complete)."""
    path = Path(path)
    arrays = {name: np.ascontiguousarray(getattr(paged, name)) for name in ARRAYS + OPTIONAL
              if getattr(paged, name) is not None}
    entries, offset = {}, 0
    for name, a in arrays.items():
        offset = -(-offset // ALIGN) * ALIGN
        entries[name] = {"dtype": a.dtype.str, "shape": list(a.shape), "offset": offset}
        offset += a.nbytes
    header = {"root": paged.root, "triangle_count": paged.triangle_count, "quantized": paged.quantized,
              "grid_step": float(paged.grid_step), "arrays": entries, "checksums": page_checksums(paged.pages)}
    blob = json.dumps(header).encode()
    start = -(-(len(MAGIC) + 8 + len(blob)) // ALIGN) * ALIGN
    temporary = path.with_name(path.name + ".partial")
    with open(temporary, "wb") as f:
        f.write(MAGIC + len(blob).to_bytes(8, "little") + blob)
        for name, a in arrays.items():
            f.seek(start + entries[name]["offset"])
            f.write(a.tobytes())
    temporary.replace(path)


class PageFile:
    """An opened page file: the paged mesh (its pages memory-mapped) and the checksums to verify them."""

    def __init__(self, path: Path):
        self.path = Path(path)
        try:
            with open(self.path, "rb") as f:
                if f.read(len(MAGIC)) != MAGIC:
                    raise SceneError(self.path.name, "not a Lantern page file (or one of another version)")
                length = int.from_bytes(f.read(8), "little")
                header = json.loads(f.read(length))
            start = -(-(len(MAGIC) + 8 + length) // ALIGN) * ALIGN
            size = self.path.stat().st_size
            arrays = {}
            for name in ARRAYS + tuple(n for n in OPTIONAL if n in header["arrays"]):
                e = header["arrays"][name]
                dtype, shape = np.dtype(e["dtype"]), tuple(e["shape"])
                end = start + e["offset"] + dtype.itemsize * int(np.prod(shape))
                if end > size:
                    raise SceneError(self.path.name, f"truncated: its {name} end at byte {end} of {size}")
                arrays[name] = np.memmap(self.path, dtype=dtype, mode="r", offset=start + e["offset"], shape=shape)
        except (OSError, ValueError, KeyError, json.JSONDecodeError) as e:
            if isinstance(e, SceneError):
                raise
            raise SceneError(self.path.name, f"could not be read as a page file: {e}") from None
        self.checksums = np.asarray(header["checksums"], np.uint64)
        if len(self.checksums) != arrays["pages"].shape[0]:
            raise SceneError(self.path.name, f"{len(self.checksums)} checksums for {arrays['pages'].shape[0]} pages")
        self.paged = PagedMesh(arrays["pages"], arrays["top_children"], arrays["top_lo"], arrays["top_hi"],
                               int(header["root"]), int(header["triangle_count"]), bool(header["quantized"]),
                               arrays["positions"], float(header["grid_step"]), arrays.get("triangle_order"))
        self.paged.verify = self.verify

    def verify(self, page_ids: np.ndarray, gathered: np.ndarray) -> None:
        """Raise naming the first gathered page whose bytes do not match its checksum."""
        for page, words in zip(page_ids, gathered):
            if zlib.crc32(np.ascontiguousarray(words).tobytes()) != int(self.checksums[page]):
                raise SceneError(self.path.name, f"corrupt: page {int(page)} does not match its checksum "
                                                 f"(re-export the scene)")
