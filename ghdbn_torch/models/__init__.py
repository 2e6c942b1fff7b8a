"""The GHDBN itself: the Instantaneous Topological Map that grows the XL states (:mod:`.itm`), the CPT
tensors and how they follow its events (:mod:`.cpt`), the online learning steps and the XH growth
tests (:mod:`.learning`, :mod:`.growth`, :mod:`.occupancy`), the feature scaling, input checks and
safetensors files, and the public façade :class:`~ghdbn_torch.models.ghdbn.GHDBN` that ties them together.
"""
