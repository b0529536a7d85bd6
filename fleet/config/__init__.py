"""Configuration: TOML -> validated pydantic objects, loaded once at the edge.

:func:`load_config` is the only function that reads a config file (through
:func:`~fleet.config.loading.read_toml`, which a study file shares); everything
below it receives a :class:`FleetConfig`. Errors are :class:`ConfigError`, whose
message names the TOML field (``reference.radius``, ``edges[2].leader``).

- :mod:`fleet.config.model`: the tables;
- :mod:`fleet.config.loading`: reading and validating them;
- :mod:`fleet.config.faults`: the fault flags of ``fleet up`` and ``fleet sim`` as fault tables.
"""

from __future__ import annotations

from fleet.config.loading import (
           ConfigError,
           load_config,
           parse_config,
           with_duration,
           with_faults,
)
from fleet.config.model import ENDPOINT_PATTERN, BusConfig, FaultConfig, FleetConfig

__all__ = ["ENDPOINT_PATTERN", "BusConfig", "ConfigError", "FaultConfig", "FleetConfig", "load_config", "parse_config", "with_duration",
           "with_faults"]
