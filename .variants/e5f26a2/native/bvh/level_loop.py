"""Breadth-first build loops (one round of launches per tree level) that run until their work queue is
empty without the host in between.

Why: a level's launches take microseconds of GPU time once the nodes are many and small, while issuing
them from Python costs about as much each; reading the queue's length back every level adds a stall.
So the current level lives on the device (``LevelLoop.state``; kernels read it instead of a launch
argument), ``advance_level`` moves it on after each round, and on CUDA the whole loop is one CUDA graph
with a conditional while node (``wp.capture_while``, CUDA 12.4+). Elsewhere the host runs the rounds
itself, reading the queue only every few levels: a round over an empty level does nothing, so running a
few too many is harmless.

A round's kernels find their task count at ``level_counts[state[LEVEL]]`` and append the next level's
tasks at ``level_counts[state[LEVEL] + 1]``; kernels over all references must do nothing but copy when
that count is zero (after an overflow, references still name tasks that will never run).
"""

from __future__ import annotations

import sys
import warnings
from typing import Callable

import warp as wp

from ..kernel_options import KERNEL_OPTIONS

wp.set_module_options(KERNEL_OPTIONS)  # (native/kernel_options.py says why)

LEVEL = 0  # state slots: the level whose tasks the next round processes,
OVERFLOW = 1  # and 1 once more levels were needed than level_counts holds
HOST_ROUNDS_PER_CHECK = 4  # without conditional graphs: rounds between two reads of the queue on CUDA


@wp.kernel
def advance_level(level_counts: wp.array(dtype=int), max_levels: int, state: wp.array(dtype=int),
                  keep_going: wp.array(dtype=wp.int32)):
    """After a round: step to the next level if this one had tasks, and say whether that one has any."""
    level = state[LEVEL]
    if level_counts[level] > 0:
        if level + 1 >= max_levels:  # park on a level nobody appends to: later rounds find no tasks
            state[OVERFLOW] = 1
            state[LEVEL] = max_levels + 1
            keep_going[0] = 0
            return
        level += 1
        state[LEVEL] = level
    keep_going[0] = wp.where(level_counts[level] > 0, 1, 0)


_loaded: set = set()  # (module name, device) loaded before a capture
_graphs_failed: dict = {}  # device alias → the error of a capture that failed there (not tried again)


def _graphs_usable(device) -> bool:
    """Conditional graph nodes (CUDA 12.4+ drivers) and no failed capture on this device so far; else the
    host drives the rounds (H100, session 4: hlbvh2 16.2 against 17.3 ms wall, the graph saving ~80 launches)."""
    return device.alias not in _graphs_failed and wp.is_conditional_graph_supported()


class LevelLoop:
    """Device-side level counter and queue lengths for one build; ``run`` drives the rounds."""

    def __init__(self, device, max_levels: int, name: str, root_tasks: int = 1):
        self.device = device
        self.max_levels = max_levels
        self.name = name
        # [max_levels] receives the tasks beyond the budget; [max_levels + 1] stays empty (see advance_level)
        self.level_counts = wp.zeros(max_levels + 2, dtype=int, device=device)
        if root_tasks:  # level 0's tasks: the root, or none where a kernel seeds them
            self.level_counts[:1].fill_(root_tasks)
        self.state = wp.zeros(2, dtype=int, device=device)
        self.keep_going = wp.ones(1, dtype=wp.int32, device=device)

    def run(self, rounds: Callable[[], None], modules=()) -> None:
        """Calls ``rounds()`` (which launches one or more levels' rounds, each followed by ``advance``)
        until the queue is empty. ``modules``: names of the kernel modules the rounds launch, loaded before
        a graph capture (no module may be compiled or loaded while one is recorded). While the device is
        already capturing (a whole build recorded by ``bvh.captured``), the loop becomes a conditional node
        of that graph, so replays run it without the host."""
        device = self.device
        if device.is_cuda and device.is_capturing:  # inside a caller's graph (a captured build): nest the loop
            if not _graphs_usable(device):
                raise RuntimeError(f"{self.name}: a host-driven level loop cannot be recorded in a CUDA graph "
                                   "(conditional graph nodes unavailable)")
            wp.capture_while(self.keep_going, rounds)
            return
        if device.is_cuda and _graphs_usable(device):
            for module in (*modules, __name__):
                if (module, device.alias) not in _loaded:
                    wp.load_module(sys.modules[module], device=device)
                    _loaded.add((module, device.alias))
            try:
                with wp.ScopedCapture(device, force_module_load=False) as capture:
                    wp.capture_while(self.keep_going, rounds)
            except Exception as error:  # nothing ran while recording: the host loop below starts afresh
                _graphs_failed[device.alias] = error
                warnings.warn(f"{self.name}: CUDA graph capture failed ({error}); building with host-driven levels")
            else:
                wp.capture_launch(capture.graph)
                return
        checks = 1 if device.is_cpu else HOST_ROUNDS_PER_CHECK
        while int(self.keep_going.numpy()[0]) != 0:
            for _ in range(checks):
                rounds()

    def advance(self) -> None:
        wp.launch(advance_level, dim=1, device=self.device,
                  inputs=[self.level_counts, self.max_levels, self.state, self.keep_going])

    def check(self) -> None:
        """Raise if the loop stopped for lack of levels (reads the device: call it once the result is needed,
        and never while recording a graph, where nothing has been written yet)."""
        if int(self.state.numpy()[OVERFLOW]) != 0:
            raise RuntimeError(f"{self.name}: more than {self.max_levels} levels")
