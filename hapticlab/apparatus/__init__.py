"""The 2-DoF manipulandum: admittance and position modes, perturbations, safety."""

from hapticlab.apparatus.admittance import AdmittanceModel, step_response
from hapticlab.apparatus.arm_geometry import ArmMeasurement, ArmMeasurementError, measure_arm
from hapticlab.apparatus.config import ApparatusSection, SafetySection
from hapticlab.apparatus.exercise import ExerciseLog, Participant, ReachingExercise
from hapticlab.apparatus.manipulandum import Manipulandum, Mode, manipulandum_from_rig
from hapticlab.apparatus.safety import SafetySupervisor, SafetyTrip

__all__ = [
    "AdmittanceModel",
    "ApparatusSection",
    "ArmMeasurement",
    "ArmMeasurementError",
    "ExerciseLog",
    "Manipulandum",
    "Mode",
    "Participant",
    "ReachingExercise",
    "SafetySection",
    "SafetySupervisor",
    "SafetyTrip",
    "manipulandum_from_rig",
    "measure_arm",
    "step_response",
]
