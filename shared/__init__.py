"""ARCAS shared library: schemas, topics, the Zenoh bus adapter and the service runtime.

Every service imports from here; nothing here imports a service.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("arcas")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0.0.0+source"
