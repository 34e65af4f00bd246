"""Where the libusb-1.0 library comes from: the system's, or else the ``libusb-package`` wheel's.

Both USB packages rangefuse uses load libusb-1.0 at run time: pyusb (discovery, control
transfers, the motor) through its ``libusb1`` backend, python-libusb1 (the isochronous
streams) through :func:`usb1.loadLibrary`. A system library is preferred (a distribution's
build, or Homebrew's); where there is none (a Windows or macOS laptop without Homebrew), the
optional ``usb`` extra (``pip install 'rangefuse[usb]'``) brings the ``libusb-package`` wheel,
which holds a built libusb-1.0 for each platform, and both packages are pointed at it.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
from typing import Any, Optional

__all__ = ["load_for_usb1", "packaged_library", "pyusb_backend", "system_library"]


def system_library() -> Optional[str]:
    """The system's libusb-1.0 as the loader finds it (``ctypes.util.find_library``), or None."""
    for name in ("usb-1.0", "libusb-1.0"):
        found = ctypes.util.find_library(name)
        if found:
            return found
    return None


def packaged_library() -> Optional[str]:
    """The path of the libusb-1.0 the ``libusb-package`` wheel holds, or None (not installed,
    or no build for this platform)."""
    try:
        import libusb_package
    except ImportError:
        return None
    path = libusb_package.get_library_path()
    return str(path) if path else None


def pyusb_backend() -> Any:
    """pyusb's libusb-1.0 backend: on the system library, else on ``libusb-package``'s; None
    when neither loads (pyusb then raises its ``NoBackendError``)."""
    import usb.backend.libusb1 as libusb1

    backend = libusb1.get_backend()
    if backend is None:
        lib = packaged_library()
        if lib is not None:
            backend = libusb1.get_backend(find_library=lambda _name: lib)
    return backend


def load_for_usb1() -> Optional[str]:
    """Point python-libusb1 at ``libusb-package``'s library when the system has none.

    Must run before python-libusb1 opens its first context (it loads the library once).
    Returns the path loaded, or None when python-libusb1 is left to find the system's.
    """
    if system_library() is not None:
        return None
    lib = packaged_library()
    if lib is None:
        return None
    import usb1

    loader = ctypes.WinDLL if os.name == "nt" else ctypes.CDLL  # type: ignore[attr-defined]
    usb1.loadLibrary(loader(lib))
    return lib
