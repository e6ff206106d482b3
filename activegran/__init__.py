"""activegran: 2-D active dry granular flows under Lees-Edwards shear at imposed pressure."""

__version__ = "0.1.0"
