"""A fixed device-memory budget split into page slots, a page table on the device, and CLOCK eviction.

Why CLOCK: an LRU needs a timestamp written on every page use and a sort at eviction; CLOCK needs one
"referenced" flag a slot, which the traversal sets when a ray enters the page (and the upload when it loads
one), and a hand the host advances at eviction, clearing flags as it passes: pages a pass keeps using survive,
pages no ray came back to go first. Pages requested in a round are never evicted in that round (they are not
resident yet), and a round loads at most one page a slot, so every round lets the rays waiting on the pages it
loaded move on: the loop ends even when one ray's walk needs more pages than the cache holds.

A round's host work is in proportion to the pages it loads, not to the cache: the hand reads and clears only
the window of flags it passes (a cache of 100M triangles has 300K slots and a round may load 30), and the
window's first flags come with the tracer's round report (``upload``'s ``flags``), so a round crosses once.

Uploads: one copy moves the upload's indices (slots, pages, evicted pages) to the device, one kernel copies
the pages into their slots and one updates the page table; the launches are recorded once (a small cache's
hundreds of rounds a pass pay Python's argument packing otherwise). Where the pages are held in host memory
(a paged layer's, a texture set's tiles) the device reads them there itself (``mapped_pages``: page-locked
memory that a CUDA kernel reads over the bus; on the CPU, the array as it is), so the host does no per-page
work: its gather had been most of an upload on the GPU machines' hosts (0.28 of a 0.32 ms upload of 34 pages
on the H200's, ``np.take`` at about 2 GB/s). Pages read from a file (``verify``: each is checked before it
reaches the device) are gathered on the host into one page-locked staging buffer (``np.take`` straight into
it, unbuffered, on several threads when large) and copied, then scattered into their slots.

The same cache serves geometry pages (``ooc.pages.PagedMesh``) and texture tiles (``ooc.texture_tiles``), both
``PageSource``s: it needs of its source only the host pages (``pages``, uint32 [count, page_words]), ``top_bytes``
(what stays resident beside the slots) and ``verify`` (a check of gathered pages, or None). A caller whose waiting
work needs several pages at once (a shading point's texels) names the slots that work already holds (``protect``):
the round's eviction passes them by.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import warp as wp

from ..kernel_options import KERNEL_OPTIONS
from ..errors import BudgetError
from .page_source import PageSource

wp.set_module_options(KERNEL_OPTIONS)  # (native/kernel_options.py says why)

CLOCK_WINDOW = 4096  # flags the hand reads back at least at a time
STAGING_BYTES = 64 << 20  # pages a copy moves at most: an upload larger than this goes in several (a staging
# buffer as large as the cache would double the device memory the budget allows)
GATHER_THREADS = min(8, os.cpu_count() or 1)
GATHER_CHUNK_BYTES = 4 << 20  # a gather smaller than this stays on the calling thread
_gather_pool: ThreadPoolExecutor | None = None


def gather_pages(pages: np.ndarray, ids: np.ndarray, out: np.ndarray) -> None:
    """``out[i] = pages[ids[i]]``, on several threads when it is large."""
    global _gather_pool
    parts = min(GATHER_THREADS, max(1, int(len(ids) * pages.shape[1] * 4 // GATHER_CHUNK_BYTES)))
    if parts == 1:
        np.take(pages, ids, axis=0, out=out, mode="clip")  # (the default mode buffers ``out``: 1.7x slower)
        return
    if _gather_pool is None:
        _gather_pool = ThreadPoolExecutor(GATHER_THREADS, thread_name_prefix="lantern-pages")
    bounds = np.linspace(0, len(ids), parts + 1).astype(np.int64)
    done = [_gather_pool.submit(np.take, pages, ids[a:b], 0, out[a:b], "clip")
            for a, b in zip(bounds[:-1], bounds[1:])]
    for f in done:
        f.result()


MAPPED_LAUNCH_WORDS = 1 << 28  # words one launch of ``copy_mapped_pages`` copies at most (a thread a word)


def mapped_pages(source: PageSource, device) -> wp.array | None:
    """``source``'s pages as one flat array a kernel on ``device`` reads (``PageCache.upload``), or None where
    they are read from a file (``verify``) or cannot be page-locked. On a CUDA device the pages move once into
    page-locked host memory (``source.pages`` then views it, and ``source.pinned`` holds it for the next cache
    over the same source): with unified addressing a kernel reads that memory at its host address."""
    if source.verify is not None:
        return None
    device = wp.get_device(device)
    words = source.page_count * source.page_words
    if not device.is_cuda:
        flat = np.ascontiguousarray(source.pages, dtype=np.uint32).reshape(-1)
        return wp.array(flat, dtype=wp.uint32, device=device, copy=False)
    if source.pinned is None:
        try:
            pinned = wp.empty(words, dtype=wp.uint32, device="cpu", pinned=True)
        except (RuntimeError, MemoryError):  # (page-locked memory refused: the pages are gathered instead)
            return None
        host = pinned.numpy().reshape(source.page_count, source.page_words)
        host[...] = source.pages
        source.pages, source.pinned = host, pinned
    return wp.array(ptr=source.pinned.ptr, dtype=wp.uint32, shape=(words,), device=device)


@wp.kernel
def copy_mapped_pages(source: wp.array(dtype=wp.uint32), indices: wp.array(dtype=int), loaded: int, first: int,
                      page_words: int, arena: wp.array(dtype=wp.uint32)):
    """Word ``first + tid`` of the upload's pages, read where the host holds them (``mapped_pages``): page k
    is ``indices[loaded + k]`` into slot ``indices[k]``."""
    i = first + wp.tid()
    k = i // page_words
    w = i % page_words
    arena[indices[k] * page_words + w] = source[indices[loaded + k] * page_words + w]


@wp.kernel
def scatter_pages(staging: wp.array(dtype=wp.uint32), indices: wp.array(dtype=int), first_slot: int,
                  page_words: int, arena: wp.array(dtype=wp.uint32)):
    """Staged page k into the slot ``indices[first_slot + k]``."""
    i = wp.tid()
    k = i // page_words
    arena[indices[first_slot + k] * page_words + i % page_words] = staging[i]


@wp.kernel
def clear_flags(referenced: wp.array(dtype=int), start: int):
    """The referenced flags of slots start, start + 1, ... (past the last back to 0), one a thread."""
    referenced[(start + wp.tid()) % referenced.shape[0]] = 0


@wp.kernel
def update_table(indices: wp.array(dtype=int), loaded: int, evicted: int, page_table: wp.array(dtype=int),
                 referenced: wp.array(dtype=int)):
    """One upload's table change from its index block (slots, then pages, then evicted pages): the evicted
    pages absent, the loaded ones in their slots, marked used (a hand's lap within one upload passes them).
    Evicted pages were resident and loaded ones absent, so no page is both."""
    i = wp.tid()
    if i < evicted:
        page_table[indices[2 * loaded + i]] = -1
    if i < loaded:
        page_table[indices[loaded + i]] = indices[i]
        referenced[indices[i]] = 1


@dataclass
class CacheStats:
    """What the cache did, for render stats and benchmarks."""

    pages_uploaded: int = 0
    bytes_uploaded: int = 0
    evictions: int = 0
    uploads: int = 0  # rounds that uploaded something


class PageCache:
    """``budget_bytes`` of device memory for one page source (module docstring): what it keeps resident (a
    paged mesh's top tree) and page slots. ``storage_dtype``: the type the slots are read as on the device
    (``storage``; ``arena`` is the same memory as words, which the uploads write)."""

    def __init__(self, paged: PageSource, budget_bytes: int, device, storage_dtype=wp.uint32):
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
        word_bytes = wp.types.type_size_in_bytes(storage_dtype)
        if (words * 4) % word_bytes:
            raise ValueError(f"pages of {words} words do not hold a whole number of {storage_dtype.__name__}")
        self.storage = wp.zeros(self.slot_count * words * 4 // word_bytes, dtype=storage_dtype, device=self.device)
        self.arena = self.storage if storage_dtype is wp.uint32 else wp.array(
            ptr=self.storage.ptr, dtype=wp.uint32, shape=(self.slot_count * words,), device=self.device,
            capacity=self.storage.capacity)
        self.page_table = wp.full(paged.page_count, -1, dtype=int, device=self.device)
        self.referenced = wp.zeros(self.slot_count, dtype=int, device=self.device)
        self.slot_page = np.full(self.slot_count, -1, np.int64)  # host mirror: which page each slot holds
        self.filled = 0  # slots [0, filled) hold a page (slots are taken in order and never emptied)
        self.hand = 0
        pinned = self.device.is_cuda
        # an upload's slots, pages and evicted pages (at most a slot each), one copy (``upload``)
        self._indices = wp.empty(3 * self.slot_count, dtype=int, device="cpu", pinned=pinned)
        self._device_indices = wp.empty(3 * self.slot_count, dtype=int, device=self.device)
        self._host_indices = self._indices.numpy()
        # a small cache's hundreds of rounds a pass each launch these: recorded once, their counts set each time
        # (packing a launch's arguments is a Python cost of about 0.1 ms; PagedTracer says more)
        record = lambda kernel, inputs: wp.launch(kernel, dim=1, inputs=inputs, device=self.device, record_cmd=True)
        self._mapped = mapped_pages(paged, self.device)
        if self._mapped is not None:
            self._device_staging = None
            self._scatter_launch = record(copy_mapped_pages,
                                          [self._mapped, self._device_indices, 0, 0, words, self.arena])
        else:  # (pages from a file: gathered on the host, staged, copied)
            self.staging_pages = min(self.slot_count, max(1, STAGING_BYTES // page_bytes))
            self._staging = wp.empty(self.staging_pages * words, dtype=wp.uint32, device="cpu", pinned=pinned)
            self._device_staging = wp.empty(self.staging_pages * words, dtype=wp.uint32, device=self.device)
            self._host_staging = self._staging.numpy().reshape(self.staging_pages, words)
            self._scatter_launch = record(scatter_pages,
                                          [self._device_staging, self._device_indices, 0, words, self.arena])
        self._table_launch = record(update_table, [self._device_indices, 0, 0, self.page_table, self.referenced])
        self._clear_launch = record(clear_flags, [self.referenced, 0])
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
        if length == 0:
            return
        self._clear_launch.set_dim(length)
        self._clear_launch.set_param_by_name("start", start)
        self._clear_launch.launch()

    @property
    def flag_window(self) -> tuple[int, int]:
        """(first slot, count): the flags the next upload's hand reads first (``upload``'s ``flags``)."""
        return self.hand, min(self.slot_count, CLOCK_WINDOW)

    def _victims(self, count: int, protect: np.ndarray | None = None, flags: np.ndarray | None = None) -> np.ndarray:
        """``count`` slots to fill: free ones first, then CLOCK: the hand takes unreferenced slots in order and
        clears the flags it passes, a window of flags at a time (the slots it takes are marked used when
        loaded, so one upload never takes a slot twice); never a slot ``protect`` (bool per slot) marks.
        ``flags``: the ``flag_window``'s flags as the caller read them back already (with other results of
        its round, so the round crosses once); a wider window is read here."""
        free = min(count, self.slot_count - self.filled)
        chosen = [np.arange(self.filled, self.filled + free)]
        self.filled += free
        need = count - free
        cleared = 0  # flags this call's laps cleared: after a whole lap, every flag is known to be clear
        while need > 0:
            start, length = self.hand, min(self.slot_count, max(4 * need, CLOCK_WINDOW))
            if cleared >= self.slot_count:
                read = np.zeros(length, np.int64)
            elif flags is not None and len(flags) >= length:
                length, read = len(flags), np.asarray(flags)
            else:
                read = self._flags(start, length)
            flags = None  # (a later lap meets what this one clears)
            window = (start + np.arange(length)) % self.slot_count
            open_slot = read == 0
            open_slot &= ~np.isin(window, np.concatenate(chosen))  # (a second lap meets this call's picks)
            if protect is not None:
                open_slot &= ~protect[window]
            unreferenced = np.flatnonzero(open_slot)
            passed = length if len(unreferenced) < need else int(unreferenced[need - 1]) + 1
            taken = unreferenced[:need]
            chosen.append(window[taken])
            self._clear(start, passed)
            cleared += passed
            self.hand = (start + passed) % self.slot_count
            need -= len(taken)
        return np.concatenate(chosen)

    def upload(self, requested: np.ndarray, protect: np.ndarray | None = None,
               flags: np.ndarray | None = None) -> int:
        """Bring in the requested pages (absent ones, at most a slot each, in the order given; the rest wait
        for a later round), evicting none of the slots ``protect`` (bool per slot) marks; returns how many
        were loaded. ``flags``: the referenced flags of ``flag_window``, read back by the caller.

        What crosses to the device: one block of indices (slots, pages, evicted pages) from page-locked
        memory, queued without a wait, and the pages: read by the kernel that copies them into their slots
        where the host holds them (module docstring), else gathered and copied a staging buffer's worth at
        a time, each chunk scattered; one more kernel updates the table."""
        room = self.slot_count - (int(np.count_nonzero(protect[: self.filled])) if protect is not None else 0)
        requested = np.asarray(requested, np.int64)[: max(room, 0)]
        n = len(requested)
        if n == 0:
            return 0
        slots = self._victims(n, protect, flags)
        evicted = self.slot_page[slots]
        evicted = evicted[evicted >= 0]
        indices = self._host_indices
        indices[:n], indices[n:2 * n], indices[2 * n:2 * n + len(evicted)] = slots, requested, evicted
        wp.copy(self._device_indices, self._indices, count=2 * n + len(evicted))
        if self._mapped is not None:
            self._copy_mapped(n)
        else:
            self._gather_and_copy(requested)
        self._table_launch.set_dim(n)
        self._table_launch.set_param_by_name("loaded", n)
        self._table_launch.set_param_by_name("evicted", len(evicted))
        self._table_launch.launch()
        self.slot_page[slots] = requested
        self.stats.pages_uploaded += n
        self.stats.bytes_uploaded += n * self.paged.page_words * 4
        self.stats.evictions += len(evicted)
        self.stats.uploads += 1
        return n

    def _copy_mapped(self, n: int) -> None:
        """The upload's ``n`` pages, each read by the device where the host holds it (``mapped_pages``)."""
        words = n * self.paged.page_words
        self._scatter_launch.set_param_by_name("loaded", n)
        for first in range(0, words, MAPPED_LAUNCH_WORDS):
            self._scatter_launch.set_dim(min(MAPPED_LAUNCH_WORDS, words - first))
            self._scatter_launch.set_param_by_name("first", first)
            self._scatter_launch.launch()

    def _gather_and_copy(self, requested: np.ndarray) -> None:
        """Pages read from a file: gathered on the host and checked, a staging buffer's worth a copy."""
        words, staging = self.paged.page_words, self._host_staging
        for a in range(0, len(requested), self.staging_pages):
            chunk = requested[a:a + self.staging_pages]
            if a:  # the last chunk's copy reads the staging buffer until it is done
                wp.synchronize_device(self.device)
            gather_pages(self.paged.pages, chunk, staging[: len(chunk)])
            if self.paged.verify is not None:
                self.paged.verify(chunk, staging[: len(chunk)])
            wp.copy(self._device_staging, self._staging, count=len(chunk) * words)
            self._scatter_launch.set_dim(len(chunk) * words)
            self._scatter_launch.set_param_by_name("first_slot", a)
            self._scatter_launch.launch()

    @property
    def nbytes(self) -> int:
        """Its device memory: the slots, the page table, the flags, the index block and a staging buffer
        (pages read from a file)."""
        held = (self.storage, self.page_table, self.referenced, self._device_staging, self._device_indices)
        return sum(a.capacity for a in held if a is not None)

    def release(self) -> None:
        for name in ("arena", "storage", "page_table", "referenced", "_mapped", "_staging", "_device_staging",
                     "_indices", "_device_indices", "_host_staging", "_host_indices", "_scatter_launch",
                     "_table_launch", "_clear_launch"):
            setattr(self, name, None)
