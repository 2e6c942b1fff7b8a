"""Goal-level imitation with a learned GHDBN (paper III, IV-B; Fig. 3, 4, 6).

:mod:`.demos` learns the approach-and-dislocate skill from generated demonstrations, unsupervised;
:mod:`.control` holds the control law (P(XL)-weighted controls toward ITM nodes, autograd Jacobian
of the feature map, damped least squares); :mod:`.loop` runs target inference and the imitation
loop; :mod:`.envs` is where it acts (2-D tabletop, NAO table plane); :mod:`.experiment` and
:mod:`.cli` run ``ghdbn imitate``.
"""
from .control import ActionFilter, PlaneFeatureMap, damped_least_squares, desired_feature_motion
from .demos import LearnedSkill, Standardiser, learn_skill
from .envs import NaoPlane, Plane2D
from .experiment import plot_strip, run_experiment
from .loop import ImitationConfig, Imitator, Pairing, Run

__all__ = ["ActionFilter", "ImitationConfig", "Imitator", "LearnedSkill", "NaoPlane", "Pairing", "Plane2D",
           "PlaneFeatureMap", "Run", "Standardiser", "damped_least_squares", "desired_feature_motion",
           "learn_skill", "plot_strip", "run_experiment"]
