"""crane-operator: the operator's console of the 9-DOF stack (SPEC.md section 11).

A separate process that sends the payload rate and the frame button over the operator channel and
shows the controller's STATUS: from a gamepad (evdev), the keyboard in a terminal, or a scripted
event file (tests, demos). It implements the protocol only (import-linter keeps it from the
controller's and the plant's code), so another console can replace it by SPEC.md alone.
"""
