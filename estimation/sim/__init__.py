"""The simulated Anklebot and the thesis's experiments.

Public API::

    from estimation.sim import Simulation, list_protocols, list_subjects, run_protocol
    sim = Simulation(protocol="mockup-test2", subject=None, seed=0, friction=True, loop=True)
    block = sim.step(n)      # dict of 1-D arrays: CSV contract columns + truth columns
    sim.profile              # nominal estimation.profile.Profile
    sim.dt_s                 # estimation.model.SAMPLE_TIME_S
    result = run_protocol("mockup-test2", seed=0)   # result.columns, result.profile
    sim.command(mode="active-2", kv_nm_per_rad=60.0)  # from the next sample (controller.py)
    sim.pop_controller_changes()                      # [ControllerState(seq=..., ...)]

    for block in RealTimePacer(sim, block_samples=20):   # absolute schedule, no drift
        publish(block)

Modules: :mod:`~estimation.sim.plant` (parameters, set-ups, nominal profile),
:mod:`~estimation.sim.friction` (stick-slip + Stribeck), :mod:`~estimation.sim.sensors`,
:mod:`~estimation.sim.subject` (presets, operation modes), :mod:`~estimation.sim.protocols`
(the thesis's experiments, JSON protocols), :mod:`~estimation.sim.simulation`,
:mod:`~estimation.sim.pacer`; the compiled loop is :mod:`estimation.sim._kernel`.
No I/O here except reading protocol and subject JSON files.
"""

from estimation.sim.controller import MODES as CONTROLLER_MODES
from estimation.sim.controller import ControllerError, ControllerState
from estimation.sim.pacer import RealTimePacer
from estimation.sim.plant import PlantParams, actuator_plant, mockup_plant
from estimation.sim.protocols import (
    PROTOCOLS,
    Protocol,
    ProtocolError,
    list_protocols,
    load_protocol,
    protocol_from_dict,
)
from estimation.sim.simulation import (
    CONTRACT_COLUMNS,
    TRUTH_COLUMNS,
    SimResult,
    Simulation,
    run_protocol,
)
from estimation.sim.subject import PRESETS, SubjectError, SubjectParams, list_subjects, load_subject

__all__ = [
    "CONTRACT_COLUMNS", "CONTROLLER_MODES", "ControllerError", "ControllerState", "PRESETS",
    "PROTOCOLS", "PlantParams", "Protocol", "ProtocolError",
    "RealTimePacer", "SimResult", "Simulation", "SubjectError", "SubjectParams", "TRUTH_COLUMNS",
    "actuator_plant", "list_protocols", "list_subjects", "load_protocol", "load_subject",
    "mockup_plant", "protocol_from_dict", "run_protocol",
]
