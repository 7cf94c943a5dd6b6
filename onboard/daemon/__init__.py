"""What runs in the daemon on the boat (``riverine daemon``, under systemd).

``app`` wires the parts under one supervisor: the vehicle link and mission executor
(``mission_service``), the sensor sessions (``sensor_hub``), the MCAP recording
(``recording``), the control socket's server (``control``), the optional Foxglove live
view (``live``) and systemd's notify protocol (``systemd_notify``).
"""
