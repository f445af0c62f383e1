from companion.core.dubins import *  # noqa: F401,F403  (the documented public path)
from companion.core.dubins import bearing_for_length, heading_to_target, in_region, length_gap, path_length

__all__ = ["bearing_for_length", "heading_to_target", "in_region", "length_gap", "path_length"]
