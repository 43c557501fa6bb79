"""starnav: render the star sky a probe's cameras see, and learn the probe's pose back from it."""

__version__ = "0.1.0"
