"""visnav: vision-based mobile-robot navigation.

Layers, lowest first (a module only imports from layers listed before it):
``errors``/``io`` -> ``geometry`` -> ``sensors`` -> ``estimation`` -> ``maps``/``vision`` ->
``sim``/``datasets`` -> ``eval`` -> capability packages -> ``cli``.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("visnav")
except PackageNotFoundError:  # running from a source tree without an install
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
