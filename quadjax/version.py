"""The package's version (also ``quadjax.__version__``; pyproject.toml states the same string)."""

__version__ = "0.1.0"
