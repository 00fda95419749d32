"""The Warp module options of every Lantern kernel module, in one place: a module's options are part of its hash,
so the kernels shipped compiled in the extension (packaging_tools/kernel_binaries.py) are found only by modules
set up exactly as they were compiled.

- No adjoints: Lantern differentiates nothing, and backward kernels would double compile times.
- CPU code for the x86-64-v2 baseline (SSE4.2, every x86-64 CPU since 2009) with Warp's own inlining flags, not
  ``-march=native``: one object file runs on every user's CPU. Measured against native on this machine's CPU
  (no AVX-512): the Cornell box 0.216 against 0.218 s, the material box 0.599 against 0.610 s (160x160, 8
  samples, same images).
- CUDA binaries (cubins) for the card's own architecture, whatever the driver: Warp would otherwise ask for PTX
  where the driver is newer than its compiler and a cubin where it is older, two files for one kernel.
"""

PORTABLE_CPU_FLAGS = ("-target-cpu x86-64-v2 -mllvm=-inline-threshold=9000 -mllvm=-inline-cold-callsite-threshold=3000"
                      " -mllvm=-slp-recursion-max-depth=4")
KERNEL_OPTIONS = {"enable_backward": False, "cpu_compiler_flags": PORTABLE_CPU_FLAGS, "cuda_output": "cubin"}
