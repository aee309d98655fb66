"""Stage 1, input/output: organised PCD files, depth images, folders of frames, ROS bags."""

from broccoli_jax.io.bag import BagError, BagFrame, BagFrameError, is_bag, iter_bag, read_bag
from broccoli_jax.io.depth import (
    DepthError,
    cloud_from_depth,
    read_depth_image,
    read_intrinsics_xml,
)
from broccoli_jax.io.folder import FrameWarning, iter_frames, iter_inputs, list_frames, list_inputs
from broccoli_jax.io.pcd import (
    PCDError,
    PCDHeader,
    parse_pcd_header,
    read_pcd,
    read_pcd_header,
    write_pcd,
)

__all__ = [
    "BagError", "BagFrame", "BagFrameError", "is_bag", "iter_bag", "read_bag",
    "DepthError", "FrameWarning", "PCDError", "PCDHeader", "cloud_from_depth", "iter_frames",
    "iter_inputs", "list_frames", "list_inputs", "parse_pcd_header", "read_depth_image",
    "read_intrinsics_xml", "read_pcd", "read_pcd_header", "write_pcd",
]
