"""
Names given to a node that it does not have: what to tell the user.

ROS drops a parameter override no node declares without a word, so a typo in a parameter
file leaves the default in force unnoticed. Every node of this package logs one line per
such override at start (``driver_common.warn_of_unused_overrides``). ``replay --params``
refuses a typo, and leaves out another sensor's setting with the same wording as the
nodes'. No rclpy here, for the replay's sake.
"""
import difflib

# A known name this similar (difflib ratio) to an unknown one is suggested: 'mag.windw_size'
# scores 0.97 against 'mag.window_size', a driver's 'accel.range_g' 0.69 against the
# calibration node's 'accel.refresh_age_s' (a shared /** section holds other nodes' names).
SUGGESTION_MIN_RATIO = 0.8


def nearest_name(name, candidates):
    """Return the candidate most similar to ``name`` (difflib ratio), or ''."""
    matches = difflib.get_close_matches(name, sorted(candidates), n=1, cutoff=0.0)
    return matches[0] if matches else ''


def merged_parameters(base, changes):
    """Return nested parameter dict ``base`` with ``changes`` applied (nested dicts merged)."""
    result = dict(base)
    for key, value in changes.items():
        if isinstance(value, dict) and isinstance(result.get(key), dict):
            value = merged_parameters(result[key], value)
        result[key] = value
    return result


def unused_parameter_messages(names, known, node_name, inapplicable=()):
    """
    Return one line per name in ``names`` that is not in ``known``: why it does nothing.

    ``inapplicable`` maps such a name to its own reason (a setting another sensor has);
    anything else may be a typo, and a close known name is suggested.
    """
    reasons = dict(inapplicable)
    messages = []
    for name in sorted(set(names) - set(known)):
        if name in reasons:
            messages.append(f"'{name}' is ignored: {reasons[name]}")
            continue
        line = f"'{name}' is not a parameter of {node_name} and is ignored"
        similar = difflib.get_close_matches(name, sorted(known), n=1,
                                            cutoff=SUGGESTION_MIN_RATIO)
        messages.append(line + (f"; did you mean '{similar[0]}'?" if similar else ''))
    return messages
