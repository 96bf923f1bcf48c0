"""ROBOSKIN touch classification (seed 003): features, SOM, prediction bias, recordings.

``features`` (Description 1), ``som`` (2-D batch SOM with labelled nodes), ``bias``
(Description 2), ``classifier`` (mask + features + SOM + bias, save/load), ``dataset`` (the
labelled recordings of ``tpc-hw label``), ``source`` (the skin as a TPC correction source).
"""
