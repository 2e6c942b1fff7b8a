"""The recognition experiments of the paper: data sources turned into one train/test split, the protocol
that learns unlabelled demonstrations and filters test activities online, the supervised baseline,
the metrics, the studies of the paper's open points, the figures and the ``ghdbn experiment`` CLI.
"""
