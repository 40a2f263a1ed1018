"""hoi: learning hand-object manipulation from RGB-D video (composition root)."""

__version__ = "0.1.0"
