"""Stage 9, tracking (thesis chapter 5): one particle filter per broccoli head, every
track and particle in one array; motion model, VFH chi-square observation model, SIR
resampling, confirmation by data association (Algorithm 5.1); past the thesis: the
filter's parameters fitted by gradient (``learn``), re-identification, a 3D motion model,
harvest grading and the field map (``harvest``)."""

from broccoli_jax.track.association import box_iou, greedy_assign
from broccoli_jax.track.config import TrackerConfig, field_velocity_px
from broccoli_jax.track.harvest import (
                                        fit_size_calibration,
                                        grade,
                                        harvest_table,
                                        merge_heads,
                                        write_field_map_csv,
                                        yield_counts,
)
from broccoli_jax.track.learn import fit_tracker, prediction_loss, sequence_loss, truth_table
from broccoli_jax.track.likelihood import particle_weights, window_features
from broccoli_jax.track.particles import (
                                        effective_sample_size,
                                        propagate,
                                        resampled_weights,
                                        systematic_resample,
)
from broccoli_jax.track.pipeline import (
    OnlineTracker,
    detect_and_observe,
    observation,
    track_frames,
    track_sequence,
)
from broccoli_jax.track.state import (
                                     LostTracks,
                                     Measurements,
                                     Observation,
                                     TrackerParams,
                                     TrackFrame,
                                     Tracks,
                                     stack_frames,
)
from broccoli_jax.track.tracker import run_sequence, tracker_init, tracker_step

__all__ = ["LostTracks", "TrackerParams", "fit_size_calibration", "fit_tracker", "grade",
           "harvest_table", "merge_heads", "prediction_loss", "resampled_weights", "sequence_loss",
           "truth_table", "write_field_map_csv", "yield_counts",
           "Measurements", "Observation", "TrackFrame", "TrackerConfig", "Tracks", "box_iou",
           "detect_and_observe", "effective_sample_size", "field_velocity_px", "greedy_assign",
           "observation", "particle_weights", "propagate", "run_sequence", "stack_frames",
           "systematic_resample", "OnlineTracker", "track_frames", "track_sequence", "tracker_init",
           "tracker_step",
           "window_features"]
