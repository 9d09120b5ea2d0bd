"""The wire of encircle: records, the scenario contract, topic names, QoS and codecs.

``records`` and ``scenario`` are pure Python (no ROS); ``topics``, ``qos`` and ``codecs``
import ROS message packages and are used only by the node adapters.
"""
