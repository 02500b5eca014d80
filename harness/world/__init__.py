"""The simulated world the firmware controls: the indenter (eq. (3)), oocytes, camera and coil
driver. Imports nothing from the rest of the harness."""
