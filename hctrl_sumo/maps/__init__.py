"""Lanelet2 maps: loading (UTM projector at origin (0, 0), as the dataset's dev-kit), the routing graph, task
routes, and conversion to a SUMO network (plain XML and netconvert).

May import: ``errors``, ``fileio``, ``paths``, ``spec``; no other stage.
"""
