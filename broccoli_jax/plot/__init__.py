"""Pictures (matplotlib): frames with their annotations, the chapter-3 stages."""

from broccoli_jax.plot.frame import label_colours, save_frame_png, show_frame
from broccoli_jax.plot.stages import edge_map, normal_map, save_stages_png, show_stages, stage_arrays

__all__ = ["edge_map", "label_colours", "normal_map", "save_frame_png", "save_stages_png",
           "show_frame", "show_stages", "stage_arrays"]
