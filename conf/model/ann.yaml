# The plain ArmNet (same parameters, frame by frame).
kind: ann
