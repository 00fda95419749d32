"""sm_90 code of Warp modules through the NVRTC Warp ships, on any machine (no GPU): PTX for the compile tests,
and registers and local-memory frame (stack plus spills) per thread from a cubin's ELF ``.nv.info``
attributes EIATTR_REGCOUNT (0x2f) and EIATTR_FRAME_SIZE (0x11)."""

from __future__ import annotations

import os
import struct

EIATTR_FRAME_SIZE = 0x11
EIATTR_REGCOUNT = 0x2F
CUDA_ARCH = 90


def nvrtc_compile(module, directory: str, extension: str = "cubin") -> bytes:
    """A Warp module's CUDA source for sm_90 through the NVRTC Warp ships (``ptx`` or ``cubin``, by the output's
    extension), on any machine."""
    import warp as wp

    options = dict(module.options)
    options.setdefault("block_dim", 256)
    options["output_arch"] = CUDA_ARCH
    source = module._run_codegen(options, is_cpu=False)[0]
    cu, out = os.path.join(directory, "module.cu"), os.path.join(directory, f"module.{extension}")
    with open(cu, "w") as f:
        f.write(source)
    wp._src.build.build_cuda(cu, CUDA_ARCH, out, pch_dir=None, use_precompiled_headers=False, config="release")
    with open(out, "rb") as f:
        return f.read()


def cubin_for(module, directory: str) -> bytes:
    return nvrtc_compile(module, directory, "cubin")


def kernel_attributes(cubin: bytes) -> dict[str, int]:
    """{"registers": n, "frame_bytes": n} of the cubin's (one) kernel, from the module-wide ``.nv.info``."""
    shoff = struct.unpack_from("<Q", cubin, 0x28)[0]
    shentsize, shnum, shstrndx = struct.unpack_from("<HHH", cubin, 0x3A)
    sections = [struct.unpack_from("<IIQQQQIIQQ", cubin, shoff + i * shentsize) for i in range(shnum)]
    names_at = sections[shstrndx][4]
    found = {}
    for name, _, _, _, offset, size, *_ in sections:
        if cubin[names_at + name:cubin.index(b"\0", names_at + name)] != b".nv.info":
            continue
        p = offset
        while p < offset + size:
            fmt, attribute = cubin[p], cubin[p + 1]
            if fmt != 4:  # fixed-size entries: no payload beyond the 4-byte header
                p += 4
                continue
            length = struct.unpack_from("<H", cubin, p + 2)[0]
            if attribute == EIATTR_REGCOUNT:
                found["registers"] = struct.unpack_from("<I", cubin, p + 8)[0]
            elif attribute == EIATTR_FRAME_SIZE:
                found["frame_bytes"] = max(found.get("frame_bytes", 0), struct.unpack_from("<I", cubin, p + 8)[0])
            p += 4 + length
    return found
