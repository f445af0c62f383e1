"""Mission config: one TOML format for every entry point (sim, fly, replay, the fake PX4).

Four jobs, a module each, all reachable from here:

- :mod:`.schema`: the sections as frozen dataclasses, each key's default, bound and meaning in
  its field; the mission's derived facts (the arena, the graph's edges and consensus time);
- :mod:`.parse`: TOML into the schema, every problem one :class:`ConfigError` line naming the
  field (``uav[2].speed_m_s: must be > 0, got -1``), unknown keys refused;
- :mod:`.generate`: seeded generated teams (``[generator]``);
- :mod:`.mapping`: the pure core's configurations (law, identifiers, avoidance, mocap screen)
  from a mission; and :mod:`.tables`, README's config table from the schema.

The graph algorithms live in :mod:`companion.core.graph` (the flight program uses them too).
World frame ENU (x east, y north), theta counter-clockwise from east, radians.
"""

from companion.config.generate import generate_uavs
from companion.config.mapping import (
    cbf_config,
    frame_map,
    ident_config,
    law_config,
    screen_config,
    velocity_ident_config,
)
from companion.config.parse import from_dict, load, parse_override, read_toml, with_overrides
from companion.config.schema import (
    AUTH_MODES,
    AVOIDANCE_METHODS,
    DEFAULT_BELIEF_LAG_S,
    DEFAULT_VELOCITY_LAG_S,
    GENERATORS,
    GRAPHS,
    LAW_NAMES,
    MOCAP_AXES,
    PLANT_MODELS,
    SECTIONS,
    Arena,
    Avoidance,
    Box,
    Comms,
    ConfigError,
    Control,
    Flight,
    Generator,
    Mission,
    MissionConfig,
    Mocap,
    Plant,
    Sim,
    Uav,
    Vehicle,
    doc,
)
from companion.config.tables import config_table, knob_table

__all__ = [
    "AUTH_MODES",
    "AVOIDANCE_METHODS",
    "DEFAULT_BELIEF_LAG_S",
    "DEFAULT_VELOCITY_LAG_S",
    "GENERATORS",
    "GRAPHS",
    "LAW_NAMES",
    "MOCAP_AXES",
    "PLANT_MODELS",
    "SECTIONS",
    "Arena",
    "Avoidance",
    "Box",
    "Comms",
    "ConfigError",
    "Control",
    "Flight",
    "Generator",
    "Mission",
    "MissionConfig",
    "Mocap",
    "Plant",
    "Sim",
    "Uav",
    "Vehicle",
    "cbf_config",
    "config_table",
    "doc",
    "frame_map",
    "from_dict",
    "generate_uavs",
    "ident_config",
    "knob_table",
    "law_config",
    "load",
    "parse_override",
    "read_toml",
    "screen_config",
    "velocity_ident_config",
    "with_overrides",
]
