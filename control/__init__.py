"""Pure math of the pliant aerial manipulator: no IO, no clocks, no globals.

Frames (see STYLE.md): ``W`` world (NED), ``B`` body (FRD, at the centre of mass), ``D`` delta base,
``E`` end effector. SI units inside; quaternions are ``wxyz``.
"""
