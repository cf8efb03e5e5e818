"""Site configuration: one TOML file per site, parsed into frozen dataclasses.

``records`` holds the dataclasses; one module per table (``tariff``, ``pumps``,
``feasibility``, ``storage``, ``optimizer``, ``demand``, ``operations``, ``site``)
documents its keys beside the code that checks them; ``load`` reads the file;
``reference`` writes ``docs/configuration.md`` from the key records.
"""

from wdn_control.model.config.demand import DELIMITERS
from wdn_control.model.config.load import SECTIONS, load_config
from wdn_control.model.config.optimizer import (
    ACQUISITIONS,
    FEASIBILITY_RULES,
    MAX_EVALUATIONS,
    METHODS,
    MODES,
)
from wdn_control.model.config.pumps import MAX_GRID_LEVELS
from wdn_control.model.config.reader import did_you_mean
from wdn_control.model.config.records import (
    BAND_STEPS,
    DEFAULT_PERIODS,
    MAX_HORIZON_DAYS,
    DemandColumn,
    DemandSettings,
    ExecutionSettings,
    ExportSettings,
    Feasibility,
    Grid,
    NightlySettings,
    NightWindow,
    ObjectiveSettings,
    OptimizerSettings,
    Period,
    PumpControl,
    SimulationSettings,
    SiteConfig,
    StorageSettings,
    TankLimits,
    TankStorage,
)
from wdn_control.model.config.site import PRESSURE_UNITS
from wdn_control.model.config.tariff import MAX_PRICE

__all__ = [
    "ACQUISITIONS", "BAND_STEPS", "DEFAULT_PERIODS", "DELIMITERS", "FEASIBILITY_RULES",
    "MAX_EVALUATIONS", "MAX_GRID_LEVELS", "MAX_HORIZON_DAYS", "MAX_PRICE", "METHODS", "MODES", "PRESSURE_UNITS",
    "SECTIONS", "DemandColumn", "DemandSettings", "ExecutionSettings", "ExportSettings",
    "Feasibility", "Grid", "NightlySettings", "NightWindow", "ObjectiveSettings", "OptimizerSettings", "Period", "PumpControl",
    "SimulationSettings", "SiteConfig", "StorageSettings", "TankLimits", "TankStorage",
    "did_you_mean", "load_config",
]
