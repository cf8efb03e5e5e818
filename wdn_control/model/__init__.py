"""The model of a site: its config, its network, the decision vector (c1, c2), tariff, units.

Imports only the bottom of the house (``errors``, ``epanet``, ``fileio``) and WNTR.
"""
