"""starnav: render the star sky a probe's cameras see, and learn the probe's pose back from it."""

from starnav.version import __version__

__all__ = ["__version__"]
