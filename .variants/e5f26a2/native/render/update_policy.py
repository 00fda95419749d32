"""How each deforming mesh's tree is updated this frame: the mode with the least update time plus expected
trace time, from a cost model calibrated on what the device measures.

Modes for a mesh whose positions moved (a mesh whose positions did not is ``unchanged``; one whose instances
alone moved is ``rigid``, served by the top level, which is rebuilt every frame anyway):
  refit        keep the tree, move its boxes (always done first: cheap, and it measures the refit tree's SAH);
  restructure  the refit tree's subtrees moved by rotations where they lower the SAH (``bvh/rotations.py``);
  local        the refit tree's exploded subtrees rebuilt alone and spliced back (``bvh/local_rebuild.py``);
  clusters     rebuild over the mesh's triangle clusters (``bvh/clusters.py``): their trees refit, grid SAH on top;
  rebuild      the full build over triangles with the pool's builder.

The model, per mesh (seconds):
  cost(mode)   = update(mode) + trace(mode)
  update(mode) = fixed[mode] + per_triangle[mode] x triangles the mode touches  (+ clustering x triangles /
                 AMORTIZE_FRAMES the first time); local touches only its subtrees' primitives, at the
                 rebuild's rate, and pays a fixed part per subtree
  trace(mode)  = trace_per_sah x pixel samples x share x SAH(mode)
where SAH(refit) is the refit tree's, measured; SAH(local) is that less the forecast saving of the subtrees
rebuilt (their excess over the quality they had when built, measured on the refit tree, less
``FORECAST_MARGIN`` of it); SAH(restructure) is the refit SAH less a fraction of it: the larger of what
the mesh's last rotation sweep removed (``ROTATION_GAIN`` for a tree not rotated since its last full build)
and ``ROTATION_RECOVERY`` of what the refits added since the tree was last built or improved (rotations
take an HLBVH2 tree below a fresh one's SAH on the captured animations, so a fresh tree is no floor);
SAH(rebuild) is the cost right after the mesh's last full build, plus ``FORECAST_MARGIN`` (it was measured at
another pose); SAH(clusters) is that times the ratio its last cluster tree had to it (``CLUSTER_SAH_RATIO``
before one is built); ``share`` is the part of the scene's rays
expected to enter the mesh: the larger of its root box's surface area over the scene's (the geometric
probability) and the part of the image its instance boxes cover (``ray_share``);
``trace_per_sah`` is seconds per pixel sample and SAH unit, fitted to each measured render
(``observe_render``). The refit is already paid when the choice is made, so refit costs its trace time alone.
Per-triangle update times start from this repository's measurements (``DEFAULT_COSTS``) and follow the
device's own timings (``observe_update``, a moving average).
"""

from __future__ import annotations

from dataclasses import dataclass, field

AMORTIZE_FRAMES = 8  # frames an animated mesh is expected to keep its topology: the clustering spread over them
CLUSTER_SAH_RATIO = 1.08  # cluster tree SAH over a full grid-SAH build's, horse and samba mean (BENCHMARKS.md)
# Fraction of a refit tree's SAH one rotation sweep removes, for a tree not rotated since its last full build
# (first sweep after one refit frame, HLBVH2: rigid_parts 0.013, cloth_fold 0.009, explosion 0.036, arm_sweep
# 0.011, horse 0.045, samba 0.049); later sweeps forecast what the mesh's own last one measured.
ROTATION_GAIN = 0.03
# Part of the SAH the refits added since a tree was last built or improved that a sweep removes (median over
# those animations' frames, rotating every frame: 0.03 to 0.26).
ROTATION_RECOVERY = 0.15
SMOOTHING = 0.3  # weight of the newest measurement in the moving averages
# A fresh tree's SAH at this frame's pose is forecast from the last build, made at another pose: the forecasts
# of rebuild and clusters carry this margin (refit's SAH is measured), so a refit within noise of a fresh
# tree is kept rather than rebuilt on a forecast's rounding.
FORECAST_MARGIN = 0.03
# The forecast is only as fresh as the last full build: a mesh whose parts drift apart (rigid pieces, an
# explosion) can have a refit tree far worse than a fresh one while the stale forecast says otherwise. So a mesh
# refit for PROBE_FRAMES frames is rebuilt once to measure a fresh tree ("probe"), where the rebuild costs no
# more than the frame's trace time; a probe that gains nothing doubles the wait before the next (up to
# MAX_PROBE_FRAMES), one that gains resets it.
PROBE_FRAMES = 8
MAX_PROBE_FRAMES = 256

# Seconds per triangle of each mode, and trace seconds per pixel sample and SAH unit. CPU: this repository's
# 2-core machine (horse, 16.8K triangles: refit 0.6, clusters 3, LBVH 4, HLBVH2 6, grid SAH 18 ms; trace:
# about 1.3 Msamples/s over trees of SAH ~20 in the material scenes). CUDA: H100 session 8 (dragon, 871K
# triangles: refit 0.25, LBVH 1.09, HLBVH2 3.99 ms; grid SAH about 3x HLBVH2; trace: 133M paths/s in the
# Cornell box, SAH ~10); clusters assumed at half an HLBVH2 build, and a rotation sweep at a quarter, until a
# GPU measures them. Each per-triangle figure follows the device's own measurements within a few frames.
DEFAULT_COSTS = {
    "cpu": {"refit": 3.5e-8, "clusters": 1.8e-7, "clustering": 4e-6, "trace": 3.8e-8, "restructure": 4.3e-7,
            "rebuild": {"lbvh": 2.4e-7, "hlbvh2": 3.6e-7, "grid_sah": 1.1e-6}},
    "cuda": {"refit": 3e-10, "clusters": 2.3e-9, "clustering": 4e-6, "trace": 7.5e-10, "restructure": 1e-9,
             "rebuild": {"lbvh": 1.3e-9, "hlbvh2": 4.6e-9, "grid_sah": 1.4e-8}},
}
# Seconds each update pays whatever the mesh's size: launches, sorts' passes and read-backs (CPU: pool updates
# of a 224-triangle sphere, forced modes, less the refit they all start with: restructure 3.6, rebuild 5.2 ms;
# a local rebuild's subtree about ten launches and two read-backs, 1 ms; CUDA assumed at a tenth). Measured
# update times are net of these before they move the per-triangle figures.
FIXED_SECONDS = {
    "cpu": {"restructure": 3.6e-3, "rebuild": 5.2e-3, "clusters": 5.2e-3, "subtree": 1e-3},
    "cuda": {"restructure": 3e-4, "rebuild": 5e-4, "clusters": 5e-4, "subtree": 1e-4},
}


@dataclass
class UpdateCosts:
    """The model's device constants, moving with what the device measures."""

    per_triangle: dict[str, float]
    trace_per_sah: float
    fixed: dict[str, float] = field(default_factory=dict)  # seconds an update of the mode pays at any size

    def seconds(self, mode: str, triangles: int) -> float:
        return self.fixed.get(mode, 0.0) + self.per_triangle[mode] * triangles

    def local_seconds(self, primitives: int, subtrees: int) -> float:
        """A local rebuild: its primitives at the full rebuild's measured rate, plus each subtree's launches."""
        return self.per_triangle["rebuild"] * primitives + self.fixed.get("subtree", 0.0) * subtrees

    @classmethod
    def for_device(cls, is_cuda: bool, builder: str) -> "UpdateCosts":
        device = "cuda" if is_cuda else "cpu"
        d = DEFAULT_COSTS[device]
        return cls({"refit": d["refit"], "clusters": d["clusters"], "clustering": d["clustering"],
                    "restructure": d["restructure"], "rebuild": d["rebuild"][builder]}, d["trace"],
                   dict(FIXED_SECONDS[device]))

    def observe_update(self, mode: str, triangles: int, seconds: float) -> None:
        """A measured update of ``triangles``: its time net of the mode's fixed part moves the per-triangle one."""
        if triangles > 0 and seconds > 0 and mode in self.per_triangle:
            old = self.per_triangle[mode]
            net = max(seconds - self.fixed.get(mode, 0.0), 0.0)
            self.per_triangle[mode] = (1 - SMOOTHING) * old + SMOOTHING * net / triangles

    def observe_render(self, seconds: float, pixel_samples: int, weighted_sah: float) -> None:
        """A finished render: ``weighted_sah`` is the scene's sum of share x SAH over its meshes."""
        if seconds > 0 and pixel_samples > 0 and weighted_sah > 0:
            measured = seconds / (pixel_samples * weighted_sah)
            self.trace_per_sah = (1 - SMOOTHING) * self.trace_per_sah + SMOOTHING * measured


@dataclass
class MeshDecision:
    """One mesh's choice this frame, with the numbers behind it (seconds), for the log and render stats."""

    key: str
    mode: str
    triangles: int
    probe: bool = False  # a rebuild to refresh a stale forecast, not the model's cheapest choice
    sah: dict[str, float] = field(default_factory=dict)  # predicted (refit: measured) SAH per candidate
    seconds: dict[str, float] = field(default_factory=dict)  # predicted update + trace time per candidate

    def line(self) -> str:
        options = ", ".join(f"{m} {self.seconds[m] * 1e3:.1f} ms (SAH {self.sah[m]:.1f})" for m in self.seconds)
        return f"{self.key}: {self.mode}{' (probe)' if self.probe else ''} [{options}]"


@dataclass
class LocalForecast:
    """What rebuilding a refit mesh's exploded subtrees would do (``bvh/local_rebuild.find_exploded``)."""

    sah_saving: float  # the tree SAH the rebuilds are forecast to remove
    primitives: int  # primitives under the subtrees
    subtrees: int


def choose(key: str, triangles: int, refit_sah: float, rebuild_sah: float, cluster_ratio: float,
           has_clusters: bool, share: float, pixel_samples: int, costs: UpdateCosts,
           rotation_gain: float = ROTATION_GAIN, built_sah: float | None = None,
           local: LocalForecast | None = None) -> MeshDecision:
    """The cheapest mode for one refit mesh (module docstring); ``built_sah``: its tree's SAH when last
    built or improved (None: as refit); ``local`` None: no subtree worth it."""
    trace = costs.trace_per_sah * pixel_samples * share
    fresh = rebuild_sah * (1.0 + FORECAST_MARGIN)
    added = max(0.0, refit_sah - (refit_sah if built_sah is None else built_sah))
    rotated = refit_sah - max(rotation_gain * refit_sah, ROTATION_RECOVERY * added)
    sah = {"refit": refit_sah, "restructure": rotated}
    update = {"refit": 0.0, "restructure": costs.seconds("restructure", triangles)}
    if local is not None and local.subtrees > 0:
        sah["local"] = refit_sah - (1.0 - FORECAST_MARGIN) * local.sah_saving
        update["local"] = costs.local_seconds(local.primitives, local.subtrees)
    sah["clusters"], sah["rebuild"] = fresh * cluster_ratio, fresh
    update["rebuild"] = costs.seconds("rebuild", triangles)
    update["clusters"] = costs.seconds("clusters", triangles) + (
        0.0 if has_clusters else costs.per_triangle["clustering"] * triangles / AMORTIZE_FRAMES)
    seconds = {m: update[m] + trace * sah[m] for m in sah}
    return MeshDecision(key, min(seconds, key=seconds.get), triangles, sah=sah, seconds=seconds)
