"""geocond: geometry conditioning of a frozen Qwen3.5 host for LIBERO-Spatial manipulation."""

__version__ = "0.1.0"
