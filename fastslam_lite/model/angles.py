"""Angle helpers shared by every model: one wrap, used everywhere (and its scalar twin)."""

import math

import numpy as np


def wrap_angle(angle):
    """Wrap angles to the half-open interval [-pi, pi).

    Parameters
    ----------
    angle : float or ndarray
        Angles in radians, any shape.

    Returns
    -------
    float or ndarray
        ``angle`` shifted by a multiple of 2*pi into [-pi, pi), same shape.
    """
    wrapped = (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi
    # For inputs a hair below -pi the modulo rounds up to 2 pi and gives +pi: fold it back.
    return np.where(wrapped >= np.pi, -np.pi, wrapped)


def wrap_scalar(angle: float) -> float:
    """:func:`wrap_angle` of one float, the very double (Python's float modulo is numpy's), without
    numpy's per-call cost: for the step-by-step loops of the true path."""
    wrapped = (angle + math.pi) % (2.0 * math.pi) - math.pi
    return -math.pi if wrapped >= math.pi else wrapped


def circular_mean(angles, weights, axis=-1):
    """Weighted circular mean, atan2(sum w sin a, sum w cos a).

    Parameters
    ----------
    angles, weights : ndarray
        Broadcastable arrays; ``weights`` need not be normalised.
    axis : int
        Axis to reduce.
    """
    s = np.sum(weights * np.sin(angles), axis=axis)
    c = np.sum(weights * np.cos(angles), axis=axis)
    return np.arctan2(s, c)
