"""What a page cache (``ooc.cache``) reads of what it pages: geometry's pages and texture tiles alike."""

from __future__ import annotations

import numpy as np


class PageSource:
    """What a page cache reads of its source (module docstring): a class with ``pages`` gets the counts here."""

    pages: np.ndarray
    pinned = None  # the page-locked host array ``pages`` views, once a CUDA cache has moved them there
    verify = None  # verify(page ids, their gathered words): a page file's checksum test (page_file.py)

    @property
    def page_words(self) -> int:
        return int(self.pages.shape[1])

    @property
    def page_count(self) -> int:
        return int(self.pages.shape[0])
