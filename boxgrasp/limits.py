"""Limits of the door, shared by the wire contract (:mod:`boxgrasp.schema`) and the checks of
what comes in (:mod:`boxgrasp.points`, :mod:`boxgrasp.scene`), so that neither imports the
other for them."""

#: Coordinates beyond this (m) are not a robot's workspace but overflow waiting to happen:
#: points, and every vector of the wire schema, are refused past it.
MAX_COORDINATE = 1e4

#: Other objects' boxes a request may carry (``scene_boxes``): the collision filter tests every
#: hand pose against each (3000 around one object cost 3 s and 0.7 GB).
MAX_SCENE_BOXES = 256
