"""What cmd/<verb> queries may carry (services/verbs.py)."""

import math

import pytest

from vicmpc.services.verbs import MAX_DECIMATION, check_arguments


@pytest.mark.parametrize("verb, args", [
    ("start", {}), ("start", {"until": 2.5}), ("start", {"until": 0}), ("start", {"until": None}),
    ("stop", {}), ("recover", {}),
    ("reset", {"scenario": "paper-fr3-contact", "strategy": "mpc", "friction": True,
               "start": False}),
    ("reset", {"friction": None}),
    ("strategy", {"name": "naive"}),
    ("config", {}), ("config", {"set": {"decimation": 3, "plan_max_age": 0.5}}),
    ("config", {"set": {"decimation": MAX_DECIMATION}}),
    ("a-verb-of-its-own", {"anything": 1}),  # left to its handler
])
def test_what_the_supervisor_sends_is_taken(verb, args):
    assert check_arguments(verb, args) is args


@pytest.mark.parametrize("verb, args, message", [
    ("start", {"until": True}, "until must be a number"),
    ("start", {"until": "1"}, "until must be a number"),
    ("start", {"until": -1.0}, "≥ 0"),
    ("start", {"until": math.nan}, "finite"),
    ("start", {"until": 1.0, "x": 1}, "unknown: x"),
    ("stop", {"until": 0}, "stop takes no arguments; unknown: until"),
    ("recover", {"now": True}, "unknown: now"),
    ("reset", {"scenario": 5}, "scenario must be one of"),
    ("reset", {"strategy": ["mpc"]}, "strategy must be one of"),
    ("reset", {"friction": "maybe"}, "friction must be true or false"),
    ("reset", {"start": "yes"}, "start must be true or false"),
    ("strategy", {}, "strategy needs name"),
    ("strategy", {"name": "evil"}, "name must be one of"),
    ("config", {"set": {"decimation": 0}}, "decimation must be an integer"),
    ("config", {"set": {"decimation": "7"}}, "decimation must be an integer"),
    ("config", {"set": {"decimation": True}}, "decimation must be an integer"),
    ("config", {"set": {"decimation": 10**12}}, "decimation must be an integer"),
    ("config", {"set": {"plan_max_age": math.nan}}, "plan_max_age must be a finite number > 0"),
    ("config", {"set": {"plan_max_age": 0.0}}, "> 0"),
    ("config", {"set": {"plan_max_age": math.inf}}, "finite"),
    ("config", {"set": {"plan_max_age": 1e308}}, "≤ 60"),
    ("config", {"set": {"x": 1}}, "cannot set 'x'"),
    ("config", {"set": [1, 2]}, "set must be a map"),
])
def test_anything_else_is_refused_naming_the_argument(verb, args, message):
    with pytest.raises(ValueError, match=message):
        check_arguments(verb, args)
