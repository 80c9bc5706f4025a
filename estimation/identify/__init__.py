"""Identification of the ankle(+mock-up)/Anklebot model (thesis chapter 3, sec. 4.1).

- :func:`identify_friction`: static, Coulomb, viscous friction from a torque ramp
  (eq. 3.8-3.11), with eq. 3.10's inertia bias corrected;
- :func:`identify_impedance`: inertia, damping, stiffness from a perturbation run
  (eq. 3.12-3.14), Welch H1 frequency response and a weighted least-squares fit;
- :func:`identify_impedance_friction_aware`: the same with the profile's friction taken
  out (time-domain least squares on the moving samples), and
  :func:`sufficient_perturbation`, the excitation that moves a joint held by friction;
- :class:`OnlineImpedanceTracker` / :func:`track_impedance`: K and B (and I) tracked
  during therapy by recursive least squares with forgetting; through active phases by
  :mod:`~estimation.identify.active` (held where not identifiable), and the split with
  the tracked K in :mod:`~estimation.identify.tracked_split`;
- :func:`identify_gravity`: mass and CoM of foot + foot-plate (eq. 3.15-3.16);
- :func:`robot_profile`, :func:`subject_profile`, :func:`combine_profiles`: profiles
  with provenance.

Numerics only: no file I/O here (the ``talus identify`` command reads and writes).
"""

from estimation.identify.excitation import ExcitationAdvice, sufficient_perturbation
from estimation.identify.friction import FrictionFit, identify_friction, thesis_arithmetic
from estimation.identify.friction_aware import (
    FrictionAwareFit,
    identify_impedance_friction_aware,
)
from estimation.identify.gravity import GravityFit, identify_gravity
from estimation.identify.impedance import (
    FrequencyResponse,
    ImpedanceFit,
    frequency_response,
    identify_impedance,
    perturbation_torque,
)
from estimation.identify.online import (
    ImpedancePrior,
    OnlineImpedanceTracker,
    SessionTracker,
    TrackedImpedance,
    body_mass_prior,
    profile_prior,
    track_impedance,
)
from estimation.identify.profiles import (
    combine_profiles,
    online_profile,
    robot_profile,
    subject_profile,
)

__all__ = [
    "ExcitationAdvice", "FrequencyResponse", "FrictionAwareFit", "FrictionFit", "GravityFit",
    "ImpedanceFit", "ImpedancePrior", "OnlineImpedanceTracker", "SessionTracker",
    "TrackedImpedance", "body_mass_prior", "combine_profiles", "frequency_response",
    "identify_friction",
    "identify_gravity", "identify_impedance", "identify_impedance_friction_aware",
    "online_profile", "perturbation_torque", "profile_prior", "robot_profile",
    "subject_profile",
    "sufficient_perturbation", "thesis_arithmetic", "track_impedance",
]
