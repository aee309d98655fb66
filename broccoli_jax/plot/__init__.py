"""Pictures (matplotlib): frames with their annotations."""

from broccoli_jax.plot.frame import label_colours, save_frame_png, show_frame

__all__ = ["label_colours", "save_frame_png", "show_frame"]
