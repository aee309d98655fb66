"""Pictures (matplotlib): frames with their annotations, the chapter-3 stages,
detections, PR curves and stage times, the CNN's probability maps, tracks."""

from broccoli_jax.plot.cnn import plot_learning_curves, show_probability
from broccoli_jax.plot.detections import (
    plot_pr_curves,
    plot_stage_times,
    save_detections_png,
    show_detections,
)
from broccoli_jax.plot.frame import label_colours, save_frame_png, show_frame
from broccoli_jax.plot.stages import edge_map, normal_map, save_stages_png, show_stages, stage_arrays
from broccoli_jax.plot.tracks import field_positions, plot_track_map, save_track_map_png, show_tracks

__all__ = ["plot_pr_curves", "plot_stage_times", "save_detections_png", "show_detections",
           "edge_map", "label_colours", "normal_map", "save_frame_png", "save_stages_png",
           "show_frame", "show_stages", "stage_arrays", "plot_learning_curves",
           "show_probability", "field_positions", "plot_track_map", "save_track_map_png",
           "show_tracks"]
