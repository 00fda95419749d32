"""Kernels compiled ahead of time and shipped in the extension, so the first render after an install loads
binaries instead of compiling for seconds (CPU) to minutes (CUDA) in front of a frozen image.

What is shipped: for every module the background preparation loads (``warmup.warm_modules``: the kernel modules
and the likeliest scenes' wavefront stages), an x86-64 object for the CPU (Linux zip only: Warp's CPU compiler
builds for the host's platform) and a cubin per CUDA architecture of ``CUDA_ARCHS``, plus PTX for
``PTX_ARCH`` that the driver compiles for any newer card none of the cubins fits.

How it is found: Warp keys a compiled module by its name and a hash of its code and options. The hash does not
depend on the name, and every Lantern module sets the same options (``kernel_options``), so the binaries are
compiled under the checkout's names (``native.…``) and, at registration, copied into Warp's kernel cache under the
installed names (``bl_ext.<repository>.lantern.native.…``). Warp then loads them as if it had compiled them
itself; a module whose code or options differ (a development build) has another hash, finds nothing under it and
is compiled as before.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

import warp as wp

from .warmup import CUDA_BLOCK_DIMS, warm_modules

CUDA_ARCHS = (75, 80, 86, 89, 90, 100, 120)  # Turing, A100, Ampere, Ada, Hopper, Blackwell (data centre, RTX 50)
PTX_ARCH = 75  # the fallback for cards of other architectures: the driver compiles it for them
CHECKOUT_PACKAGE = "native"  # the core's package name where the binaries are compiled


def cuda_block_dim(module) -> int | None:
    return CUDA_BLOCK_DIMS.get(module.name.rsplit(".", 1)[-1])


def compile_binaries(out_dir: Path, cuda_archs=CUDA_ARCHS, cpu: bool = True, ptx_arch: int | None = PTX_ARCH,
                     on_module=None, modules: list | None = None) -> list[Path]:
    """Compile every warm module (or ``modules``) into ``out_dir/<module identifier>/``, from a checkout's
    ``native`` package."""
    out_dir = Path(out_dir)
    written = []
    for module in warm_modules() if modules is None else modules:
        if not module.name.startswith(CHECKOUT_PACKAGE + "."):
            raise RuntimeError(f"compile the binaries from a checkout ('{module.name}' is not under 'native')")
        targets = []
        if cpu:
            targets.append(("cpu", 1, None, False))
        targets += [("cuda", cuda_block_dim(module), arch, False) for arch in cuda_archs]
        if ptx_arch is not None:
            targets.append(("cuda", cuda_block_dim(module), ptx_arch, True))
        for kind, block_dim, arch, use_ptx in targets:
            identifier = module.get_module_identifier(block_dim=block_dim)
            module_dir = out_dir / identifier
            options = module.resolve_options(wp.config, block_dim=block_dim)
            device = wp.get_device("cpu") if kind == "cpu" else None
            name = module._get_compile_output_name(device, arch, use_ptx=use_ptx, block_dim=block_dim)
            if not (module_dir / name).exists():
                module_dir.mkdir(parents=True, exist_ok=True)
                module._compile(device, str(module_dir), output_name=name, output_arch=arch, use_ptx=use_ptx,
                                options=options)
            written.append(module_dir / name)
        if on_module is not None:
            on_module(module.name)
    return written


def load_ptx_fallback(module, device, block_dim: int | None) -> bool:
    """On a card none of the shipped cubins fits (its architecture was not compiled for), load the shipped PTX:
    the driver compiles it for the card, in a fraction of Warp's compile from source. False when there is a
    cubin for the card, no PTX, or the driver cannot read it (older than Warp's compiler): Warp compiles then."""
    if not device.is_cuda:
        return False
    identifier = module.get_module_identifier(block_dim=block_dim)
    folder = Path(wp.config.kernel_cache_dir) / identifier
    cubin = folder / module._get_compile_output_name(device, block_dim=block_dim)
    ptx = folder / module._get_compile_output_name(None, PTX_ARCH, use_ptx=True, block_dim=block_dim)
    meta = folder / module._get_meta_name(block_dim=block_dim)
    if cubin.exists() or not ptx.exists() or not meta.exists():
        return False
    try:
        module.load(device, block_dim=block_dim, binary_path=str(ptx), meta_path=str(meta))
    except Exception:
        return False
    return True


def drop_sources(out_dir: Path) -> None:
    """Delete the sources Warp wrote to compile (the binaries and their .meta are what load); after every
    compiling process finished (a CPU compile reads its source file)."""
    for source in (*Path(out_dir).glob("*/*.cpp"), *Path(out_dir).glob("*/*.cu")):
        source.unlink()


@dataclass
class InstallReport:
    """What ``install_binaries`` did: files copied into the cache, and those already there."""

    copied: int = 0
    present: int = 0


def install_binaries(shipped: Path, native_package: str, cuda_arch: int | None = None,
                     cache_dir: str | Path | None = None) -> InstallReport:
    """Copy the shipped binaries into Warp's kernel cache under the core's installed package name
    (``native_package``, e.g. ``bl_ext.user_default.lantern.native``): every module's CPU object, its cubin for
    ``cuda_arch`` (the card renders will use; None: no card) and its PTX. Files already there are left alone.

    The hashes are not checked here (computing them all is 0.3 s of Python on this 2-core machine): a module
    whose hash differs from the shipped one's looks for another folder, and compiles as it would have."""
    shipped = Path(shipped)
    cache = Path(cache_dir or wp.config.kernel_cache_dir)
    wanted = [".o", ".meta", f".sm{PTX_ARCH}.ptx"] + ([f".sm{cuda_arch}.cubin"] if cuda_arch else [])
    prefix = f"wp_{CHECKOUT_PACKAGE}."
    report = InstallReport()
    for source in sorted(shipped.iterdir()) if shipped.is_dir() else []:
        if not source.name.startswith(prefix):
            continue
        installed = f"wp_{native_package}." + source.name[len(prefix):]
        target = cache / installed
        for f in source.iterdir():
            if not any(f.name.endswith(suffix) for suffix in wanted):
                continue
            name = installed + f.name[len(source.name):]
            if (target / name).exists():
                report.present += 1
                continue
            target.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(f, target / (name + ".part"))
            (target / (name + ".part")).replace(target / name)  # (whole or absent: a load never sees half)
            report.copied += 1
    return report


def main(argv=None) -> int:
    """``python -m native.kernel_binaries --out DIR [--archs 75,80] [--cpu] [--ptx]``: one compiling process
    (the packaging runs several side by side, each a share of the targets)."""
    import argparse

    from .device import init_warp

    parser = argparse.ArgumentParser(description=main.__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--archs", default="")
    parser.add_argument("--cpu", action="store_true")
    parser.add_argument("--ptx", action="store_true")
    parser.add_argument("--list", type=Path, help="write the paths of the binaries here, one a line")
    args = parser.parse_args(argv)
    init_warp()
    archs = [int(a) for a in args.archs.split(",") if a]
    written = compile_binaries(args.out, archs, cpu=args.cpu, ptx_arch=PTX_ARCH if args.ptx else None)
    drop_sources(args.out)
    if args.list is not None:
        args.list.write_text("".join(f"{p}\n" for p in written))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
