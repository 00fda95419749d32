"""Out-of-core geometry: a mesh's BVH and triangles cut into fixed-size pages (``pages``), a fixed device-memory
cache of page slots with a page table and CLOCK eviction (``cache``), and closest-hit tracing through them whose
rays park on an absent page and resume once the host has uploaded it (``trace``). A scene larger than the
device's memory renders through a cache of any size of at least one page; a scene that fits is all resident
after the first pass."""
