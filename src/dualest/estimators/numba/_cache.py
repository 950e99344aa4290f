"""numba's disk cache of this package's kernels, invalidated when any of the package's source files changes.

numba keys a cached kernel on the modification time and size of the one file that defines it
(``cache=True``), so a kernel that calls a function of another file is read back stale after that
file changes: the run kernels of :mod:`.runner` would go on running the previous filter step after an
edit of :mod:`.jkf`, silently (an editable install that pulls a change to one file is in that case).
The locators installed here add to numba's stamp the digest of the contents of every ``.py`` file of
this package, so a change anywhere in it recompiles every kernel of it.
"""

from __future__ import annotations

import hashlib
import os
from functools import lru_cache

_HERE = os.path.dirname(os.path.abspath(__file__))


def source_digest(folder: str = _HERE) -> str:
    """The SHA-256 of the names and contents of the ``.py`` files directly in ``folder``, in sorted order."""
    h = hashlib.sha256()
    for name in sorted(os.listdir(folder)):
        if name.endswith(".py"):
            h.update(name.encode() + b"\0")
            with open(os.path.join(folder, name), "rb") as f:
                h.update(f.read())
            h.update(b"\0")
    return h.hexdigest()


@lru_cache(maxsize=1)
def _digest() -> str:
    return source_digest()


def _stamped(base):
    class PackageStamped(base):
        """numba's ``base`` locator for this package's kernels, its stamp with :func:`source_digest` added."""

        @classmethod
        def from_function(cls, py_func, py_file):
            if os.path.dirname(os.path.abspath(py_file)) != _HERE:
                return None
            return super().from_function(py_func, py_file)

        def get_source_stamp(self):
            return (super().get_source_stamp(), _digest())

    PackageStamped.__name__ = PackageStamped.__qualname__ = f"PackageStamped{base.__name__}"
    return PackageStamped


_SOURCE_FILE_LOCATORS = ("UserProvidedCacheLocator", "InTreeCacheLocator", "UserWideCacheLocator")
"""numba's locators of kernels defined in a source file (``NUMBA_CACHE_DIR``, ``__pycache__``, the user's cache)."""


def install() -> None:
    """Put the stamped locators before numba's own (once per process).  ``CacheImpl._locator_classes`` is numba's
    internal list (numba 0.59-0.68); where a numba lacks it, its own stamps stay and a warning says so."""
    try:
        from numba.core.caching import CacheImpl

        classes = list(CacheImpl._locator_classes)
    except (ImportError, AttributeError):
        import warnings

        warnings.warn("this numba has no CacheImpl._locator_classes: its disk cache of dualest's kernels is stamped "
                      "with each kernel's own file only (clear __pycache__ after editing the engine)", stacklevel=2)
        return
    if getattr(CacheImpl, "_dualest_stamped", False):
        return
    own = [c for c in classes if c.__name__ in _SOURCE_FILE_LOCATORS]
    CacheImpl._locator_classes = [_stamped(c) for c in own] + classes
    CacheImpl._dualest_stamped = True
