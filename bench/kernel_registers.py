"""Registers and local-memory frame (stack plus spills) per thread of the cast kernels, from sm_90 cubins that
Warp's NVRTC compiles on any machine: what a register cap costs in spills, without a GPU.

    python3 -m bench.kernel_registers --caps 0,64,80,96 --widths 4,8

Reads the cubin's ELF ``.nv.info`` attributes EIATTR_REGCOUNT (0x2f) and EIATTR_FRAME_SIZE (0x11). Prints a
table last.
"""

from __future__ import annotations

import argparse
import os
import struct
import tempfile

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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--caps", default="0,64,80,96", help="register caps (0: none)")
    parser.add_argument("--widths", default="4,8", help="mesh tree widths of the traversal")
    args = parser.parse_args()
    import warp as wp

    wp.config.quiet = True
    wp.init()
    from native.trace.cast import capped_cast_kernel

    rows = []
    for width in (int(w) for w in args.widths.split(",")):
        for cap in (int(c) for c in args.caps.split(",")):
            with tempfile.TemporaryDirectory() as directory:
                found = kernel_attributes(cubin_for(capped_cast_kernel(cap, width=width).module, directory))
            rows.append((width, cap, found.get("registers", -1), found.get("frame_bytes", -1)))
            print(f"width {width}, cap {cap}: {rows[-1][2]} registers, {rows[-1][3]} frame bytes", flush=True)
    print("width | register cap | registers | local frame bytes (stack + spills)")
    for width, cap, registers, frame in rows:
        print(f"{width} | {cap or 'none'} | {registers} | {frame}")


if __name__ == "__main__":
    main()
