"""Data, not code: the scenario files of the paper's experiments, the frozen gains, the identified
parameters and the paper's tables, plus the generator scripts on top (generate.py). Nothing
imports this package (tests/test_layers.py); it is a package only so that an install ships the data.
"""
