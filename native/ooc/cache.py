"""A fixed device-memory budget split into page slots, a page table on the device, and CLOCK eviction.

Why CLOCK: an LRU needs a timestamp written on every page use and a sort at eviction; CLOCK needs one
"referenced" flag a slot, which the traversal sets when a ray enters the page (and the upload when it loads
one), and a hand the host advances at eviction, clearing flags as it passes: pages a pass keeps using survive,
pages no ray came back to go first. Pages requested in a round are never evicted in that round (they are not
resident yet), and a round loads at most one page a slot, so every round lets the rays waiting on the pages it
loaded move on: the loop ends even when one ray's walk needs more pages than the cache holds.

A round's host work is in proportion to the pages it loads, not to the cache: the hand reads back and clears
only the window of flags it passes (a cache of 100M triangles has 300K slots and a round may load 30).

Uploads: the host gathers the round's pages into one page-locked staging buffer (``np.take`` straight into it,
on several threads: numpy's take releases the GIL, and one thread's gather, not the copy, was most of a round's
time on the H100 machine), one copy moves it to the device, one kernel scatters the pages into their slots and
the page table follows.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import warp as wp

from ..kernel_options import KERNEL_OPTIONS
from ..errors import BudgetError
from .pages import PagedMesh

wp.set_module_options(KERNEL_OPTIONS)  # (native/kernel_options.py says why)

CLOCK_WINDOW = 4096  # flags the hand reads back at least at a time
GATHER_THREADS = min(8, os.cpu_count() or 1)
GATHER_CHUNK_BYTES = 4 << 20  # a gather smaller than this stays on the calling thread
_gather_pool: ThreadPoolExecutor | None = None


def gather_pages(pages: np.ndarray, ids: np.ndarray, out: np.ndarray) -> None:
    """``out[i] = pages[ids[i]]``, on several threads when it is large."""
    global _gather_pool
    parts = min(GATHER_THREADS, max(1, int(len(ids) * pages.shape[1] * 4 // GATHER_CHUNK_BYTES)))
    if parts == 1:
        np.take(pages, ids, axis=0, out=out)
        return
    if _gather_pool is None:
        _gather_pool = ThreadPoolExecutor(GATHER_THREADS, thread_name_prefix="lantern-pages")
    bounds = np.linspace(0, len(ids), parts + 1).astype(np.int64)
    done = [_gather_pool.submit(np.take, pages, ids[a:b], 0, out[a:b]) for a, b in zip(bounds[:-1], bounds[1:])]
    for f in done:
        f.result()


@wp.kernel
def scatter_pages(staging: wp.array(dtype=wp.uint32), slots: wp.array(dtype=int), page_words: int,
                  arena: wp.array(dtype=wp.uint32)):
    i = wp.tid()
    k = i // page_words
    arena[slots[k] * page_words + i % page_words] = staging[i]


@wp.kernel
def load_slots(pages: wp.array(dtype=int), slots: wp.array(dtype=int), page_table: wp.array(dtype=int),
               referenced: wp.array(dtype=int)):
    """The loaded pages into the table, their slots marked used (a hand's lap within one upload passes them)."""
    i = wp.tid()
    page_table[pages[i]] = slots[i]
    referenced[slots[i]] = 1


@wp.kernel
def absent_pages(pages: wp.array(dtype=int), page_table: wp.array(dtype=int)):
    page_table[pages[wp.tid()]] = -1


@dataclass
class CacheStats:
    """What the cache did, for render stats and benchmarks."""

    pages_uploaded: int = 0
    bytes_uploaded: int = 0
    evictions: int = 0
    uploads: int = 0  # rounds that uploaded something


class PageCache:
    """``budget_bytes`` of device memory for one paged mesh: its top tree (always resident) and page slots."""

    def __init__(self, paged: PagedMesh, budget_bytes: int, device):
        self.device = wp.get_device(device)
        self.paged = paged
        page_bytes = paged.page_words * 4
        self.slot_count = int((budget_bytes - paged.top_bytes) // page_bytes)
        if self.slot_count < 1:
            raise BudgetError(f"a GPU cache budget of {budget_bytes / 2**20:.2f} MiB holds the top tree "
                              f"({paged.top_bytes / 2**20:.2f} MiB) but not one {page_bytes // 1024} KiB page: "
                              f"raise it to at least {(paged.top_bytes + page_bytes) / 2**20:.2f} MiB")
        self.slot_count = min(self.slot_count, paged.page_count)
        words = paged.page_words
        self.arena = wp.zeros(self.slot_count * words, dtype=wp.uint32, device=self.device)
        self.page_table = wp.full(paged.page_count, -1, dtype=int, device=self.device)
        self.referenced = wp.zeros(self.slot_count, dtype=int, device=self.device)
        self.slot_page = np.full(self.slot_count, -1, np.int64)  # host mirror: which page each slot holds
        self.filled = 0  # slots [0, filled) hold a page (slots are taken in order and never emptied)
        self.hand = 0
        pinned = self.device.is_cuda
        self._staging = wp.empty(self.slot_count * words, dtype=wp.uint32, device="cpu", pinned=pinned)
        self._device_staging = wp.empty(self.slot_count * words, dtype=wp.uint32, device=self.device)
        self.stats = CacheStats()

    @property
    def resident(self) -> int:
        return self.filled

    def _wrapped(self, start: int, length: int) -> list[slice]:
        """Slots start, start + 1, ... (``length`` of them, past the last back to 0) as at most two slices."""
        first = min(length, self.slot_count - start)
        return [slice(start, start + first)] + ([slice(0, length - first)] if length > first else [])

    def _flags(self, start: int, length: int) -> np.ndarray:
        """The referenced flags of those slots, read back."""
        return np.concatenate([self.referenced[part].numpy() for part in self._wrapped(start, length)])

    def _clear(self, start: int, length: int) -> None:
        for part in self._wrapped(start, length):
            self.referenced[part].zero_()

    def _victims(self, count: int) -> np.ndarray:
        """``count`` slots to fill: free ones first, then CLOCK: the hand takes unreferenced slots in order and
        clears the flags it passes, a window of flags at a time (the slots it takes are marked used when
        loaded, so one upload never takes a slot twice)."""
        free = min(count, self.slot_count - self.filled)
        chosen = [np.arange(self.filled, self.filled + free)]
        self.filled += free
        need = count - free
        while need > 0:
            start, length = self.hand, min(self.slot_count, max(4 * need, CLOCK_WINDOW))
            window = (start + np.arange(length)) % self.slot_count
            open_slot = self._flags(start, length) == 0
            open_slot &= ~np.isin(window, np.concatenate(chosen))  # (a second lap meets this call's picks)
            unreferenced = np.flatnonzero(open_slot)
            passed = length if len(unreferenced) < need else int(unreferenced[need - 1]) + 1
            taken = unreferenced[:need]
            chosen.append(window[taken])
            self._clear(start, passed)
            self.hand = (start + passed) % self.slot_count
            need -= len(taken)
        return np.concatenate(chosen)

    def upload(self, requested: np.ndarray) -> int:
        """Bring in the requested pages (absent ones, at most a slot each; the rest wait for a later round);
        returns how many were loaded."""
        requested = np.asarray(requested, np.int64)[: self.slot_count]
        if len(requested) == 0:
            return 0
        slots = self._victims(len(requested))
        evicted = self.slot_page[slots]
        evicted = evicted[evicted >= 0]
        words = self.paged.page_words
        staging = self._staging.numpy().reshape(self.slot_count, words)
        gather_pages(self.paged.pages, requested, staging[: len(requested)])
        if self.paged.verify is not None:  # pages read from a file: each checked before it reaches the device
            self.paged.verify(requested, staging[: len(requested)])
        n = len(requested) * words
        wp.copy(self._device_staging, self._staging, count=n)
        slot_array = wp.array(slots.astype(np.int32), dtype=int, device=self.device)
        wp.launch(scatter_pages, dim=n, inputs=[self._device_staging, slot_array, words, self.arena],
                  device=self.device)
        if len(evicted):
            wp.launch(absent_pages, dim=len(evicted), device=self.device,
                      inputs=[wp.array(evicted.astype(np.int32), dtype=int, device=self.device), self.page_table])
        wp.launch(load_slots, dim=len(requested), device=self.device,
                  inputs=[wp.array(requested.astype(np.int32), dtype=int, device=self.device), slot_array,
                          self.page_table, self.referenced])
        self.slot_page[slots] = requested
        self.stats.pages_uploaded += len(requested)
        self.stats.bytes_uploaded += n * 4
        self.stats.evictions += len(evicted)
        self.stats.uploads += 1
        return len(requested)

    def release(self) -> None:
        for name in ("arena", "page_table", "referenced", "_staging", "_device_staging"):
            setattr(self, name, None)
