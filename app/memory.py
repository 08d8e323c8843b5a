"""Memory the process has freed, handed back to the system."""

import ctypes
import ctypes.util
import gc
from functools import lru_cache


def release_freed_memory() -> None:
    """Collect garbage, then have glibc return its arenas' free pages (no-op elsewhere).

    A large read or solve (a whole pathlet's SPARQL results, an optimum's model) frees
    hundreds of MB, but glibc keeps freed pages for reuse: without this a replica holds each
    such peak for good.
    """
    gc.collect()
    trim = _malloc_trim()
    if trim is not None:
        trim(0)


@lru_cache(maxsize=1)
def _malloc_trim():
    """glibc's malloc_trim, or None where the C library has none."""
    name = ctypes.util.find_library("c")
    return getattr(ctypes.CDLL(name), "malloc_trim", None) if name else None
