"""SIL plant of the tracked mower: vehicle, motor controller, GNSS, IMU, vibration, fuel."""

from hil.plant.fuel import FuelParams
from hil.plant.gnss import GnssParams
from hil.plant.imu import ImuParams
from hil.plant.injection import PLANT_FAULTS, FaultSpec
from hil.plant.plant import Plant, PlantOutput, SensorsConfig
from hil.plant.truth import TRUTH_COLUMNS, TruthLog, TruthState
from hil.plant.vehicle import MotorControllerParams, PlantParams
from hil.plant.vibration import VibrationParams

__all__ = [
           "PLANT_FAULTS",
           "TRUTH_COLUMNS",
           "FaultSpec",
           "FuelParams",
           "GnssParams",
           "ImuParams",
           "MotorControllerParams",
           "Plant",
           "PlantOutput",
           "PlantParams",
           "SensorsConfig",
           "TruthLog",
           "TruthState",
           "VibrationParams",
]
