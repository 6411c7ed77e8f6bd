"""Notebook 00's reference answer."""
import math


def contact_time(h0, radius, g):
    """Seconds until a ball released at rest, centre at height h0, first touches the plane z = 0.

    Its lowest point starts h0 - radius above the plane and falls (1/2) g t^2.
    """
    h0, radius, g = float(h0), float(radius), float(g)
    if radius <= 0 or g <= 0:
        raise ValueError(f"radius, g: got {radius}, {g}, expected both > 0")
    if h0 < radius:
        raise ValueError(f"h0: got {h0}, expected at least the radius {radius} (the ball starts above the floor)")
    return math.sqrt(2.0 * (h0 - radius) / g)
