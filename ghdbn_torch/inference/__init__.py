"""Inference on the GHDBN's tensors: the exact flat filter, smoother and likelihood (:mod:`.exact`), the
node Gaussians (:mod:`.emission`), EM(η) on one XH's chain (:mod:`.online_em`), the particle and
Rao-Blackwellised filters, the GHDBN as a Pyro model (:mod:`.pyro_model`), and the checks of frames and
sequences at inference's own boundary (:mod:`.checks`).
"""
