"""Orientation filter, pedestrian dead reckoning, ZUPT INS and position-error metrics."""
