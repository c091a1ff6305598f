"""The package version, in a module of its own so that the modules that record it in what they
write (manifests, dataset cards) import it without importing the package ``__init__``."""
__version__ = "0.1.0"
