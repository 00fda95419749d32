"""Every kernel module compiles for CUDA (sm_90, the H100/H200 of the GPU machine) with NVRTC, which Warp
ships: no GPU needed, so CI catches what only the CUDA branches of the native snippets (``#if
__CUDA_ARCH__``) or the CUDA code generator would break. Uses Warp 1.19's module code generation
directly (``warp-lang`` is pinned)."""

from __future__ import annotations

import importlib

import pytest
import warp as wp

from native.warmup import KERNEL_MODULES  # noqa: E402  (every module with kernels, one list)


def compile_for_cuda(module: wp.context.Module, tmp_path) -> str:
    """The module's CUDA source through NVRTC; returns the PTX."""
    from tests.native.nvrtc import nvrtc_compile

    return nvrtc_compile(module, str(tmp_path), "ptx").decode()


@pytest.mark.parametrize("name", KERNEL_MODULES)
def test_kernel_module_compiles_for_cuda(name, tmp_path):
    importlib.import_module(name)
    ptx = compile_for_cuda(wp.get_module(name), tmp_path)
    assert ".entry" in ptx
    if name == "native.bvh.grid_levels":  # the warp-aggregated bins: match and reduce, integer atomics
        assert "match.any" in ptx and "redux.sync" in ptx


def test_generated_kernels_compile_for_cuda(tmp_path):
    """The per-scene wavefront stages (diffuse only, and every feature on) and the register-capped cast kernel
    live in modules of their own."""
    from native.integrator.materials import MaterialFeatures
    from native.integrator.pathtracer import SceneFeatures
    from native.integrator.wavefront import wavefront_kernels
    from native.trace.cast import cast_rays_kernel

    every_lobe = MaterialFeatures(glossy=True, transmission=True, transparency=True, mixed=True)
    for kernel in (wavefront_kernels(SceneFeatures(True, True, True, True))["shade"], cast_rays_kernel,
                   wavefront_kernels(SceneFeatures(True, True, True, True, every_lobe, True, True))["shade"]):
        ptx = compile_for_cuda(kernel.module, tmp_path)
        assert ptx.count(".entry") == (1 if kernel is cast_rays_kernel else 6)


def test_refit_reads_sibling_boxes_through_l2_in_vector_loads(tmp_path):
    """The bottom-up refit's sibling reads are 16- and 8-byte loads that bypass L1, its slot writes vector
    stores: what ``intrinsics.load_float4_from_l2`` and ``store_float4`` are for."""
    importlib.import_module("native.bvh.refit")
    ptx = compile_for_cuda(wp.get_module("native.bvh.refit"), tmp_path)
    assert "ld.global.cg.v4.f32" in ptx and "ld.global.cg.v2.f32" in ptx
    assert "st.global.v4.f32" in ptx and "st.global.v2.f32" in ptx


def test_one_block_build_synchronises_its_block(tmp_path):
    """The one-block grid-SAH build's barriers reach the PTX (``__syncthreads`` is ``bar.sync``)."""
    importlib.import_module("native.bvh.grid_one_block")
    ptx = compile_for_cuda(wp.get_module("native.bvh.grid_one_block"), tmp_path)
    entry = ptx[ptx.index(".entry build_in_one_block"):]
    entry = entry[:entry.find(".entry", 1)] if ".entry" in entry[1:] else entry
    assert "bar.sync" in entry


def test_traversal_reads_node_rows_in_read_only_vector_loads(tmp_path):
    """The cast kernel's wide-node rows, leaf corners and top-level boxes are 16-byte loads through the
    read-only cache (``intrinsics.load_vec4_read_only``); Warp's vec4 indexing would give four 4-byte loads
    each, and only the ray's own components (and a few ints) remain scalar."""
    from native.trace.cast import cast_rays_kernel

    ptx = compile_for_cuda(cast_rays_kernel.module, tmp_path)
    assert ptx.count("ld.global.nc.v4.f32") >= 10
    assert ptx.count("ld.global.f32") <= 24


def test_binning_adds_counts_without_waiting_for_them(tmp_path):
    """The level loop's binning adds counts and weights with warp-summed adds whose results nothing reads
    (``intrinsics.aggregated_bin_add``: ``redux.sync.add``, which ptxas turns into fire-and-forget REDs),
    not with ``aggregated_increment``, whose returned count is broadcast with ``shfl.sync`` and makes each
    add a round trip (session 8: three per reference and level, ATOMG in the SASS)."""
    importlib.import_module("native.bvh.grid_levels")
    ptx = compile_for_cuda(wp.get_module("native.bvh.grid_levels"), tmp_path)
    entry = ptx[ptx.index(".entry bin_references"):]
    entry = entry[:entry.find(".entry", 1)] if ".entry" in entry[1:] else entry
    assert "redux.sync.add" in entry
    assert "shfl.sync" not in entry


def test_cast_kernel_stays_within_its_register_cap():
    """The cast kernel's sm_90 cubin (``tests.native.nvrtc`` reads its attributes): at most its 64-register cap,
    and a frame that holds at least the traversal stack."""
    import tempfile

    from native.trace.cast import CAST_MAX_REGISTERS, cast_rays_kernel
    from native.trace.traverse import STACK_SIZE
    from tests.native.nvrtc import cubin_for, kernel_attributes

    with tempfile.TemporaryDirectory() as directory:
        found = kernel_attributes(cubin_for(cast_rays_kernel.module, directory))
    assert 0 < found["registers"] <= CAST_MAX_REGISTERS
    assert found["frame_bytes"] >= 4 * STACK_SIZE
