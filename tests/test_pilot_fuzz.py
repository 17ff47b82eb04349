"""The pilot page's messages, fuzzed: whatever arrives on the socket, the validator either gives a
message of the allowed shapes or refuses it with its own one-line error, and it accepts exactly
the allowed shapes (checked against a plain restatement of them here)."""

import json
import math

from hypothesis import example, given, settings
from hypothesis import strategies as st

from saps_mjx import pilot

FUZZ = settings(max_examples=300, deadline=None, database=None)
FIELDS = ("held", "events", "pad", "stop", "next", "start")

# what a lax validator would take for a bool, a number or a key (JSON's own types only are allowed)
coercible = st.sampled_from([0, 1, 1.0, "true", "false", "1", "0.5", "KeyW", [], {}])
scalars = st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=40) | coercible
json_values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=4) |
                           st.dictionaries(st.text(max_size=6), inner, max_size=4), max_leaves=12)
codes = st.sampled_from(sorted(pilot.KNOWN_KEYS)) | st.text(max_size=pilot.MAX_CODE + 2)
numbers = st.integers(-10, 10) | st.integers() | st.floats()
events = st.fixed_dictionaries({"code": codes, "down": st.booleans()}, optional={"time_s": json_values}) | json_values
pads = st.none() | st.fixed_dictionaries({"axes": st.lists(numbers, max_size=pilot.MAX_PAD_VALUES + 2),
                                          "buttons": st.lists(numbers, max_size=pilot.MAX_PAD_VALUES + 2)},
                                         optional={"x": json_values}) | json_values
near_valid = st.fixed_dictionaries({}, optional={
    "held": st.lists(codes, max_size=pilot.MAX_KEYS + 2) | json_values,
    "events": st.lists(events, max_size=pilot.MAX_KEYS + 2) | json_values,
    "pad": pads, "stop": st.booleans() | json_values, "next": st.booleans() | json_values,
    "start": st.booleans() | json_values, "extra": json_values})
good_codes = st.sampled_from(sorted(pilot.KNOWN_KEYS)) | st.text(max_size=pilot.MAX_CODE)
good_numbers = st.integers(-10, 10) | st.floats(allow_nan=False, allow_infinity=False)
valid = st.fixed_dictionaries({}, optional={
    "held": st.lists(good_codes, max_size=pilot.MAX_KEYS),
    "events": st.lists(st.fixed_dictionaries({"code": good_codes, "down": st.booleans()}), max_size=pilot.MAX_KEYS),
    "pad": st.none() | st.fixed_dictionaries({"axes": st.lists(good_numbers, max_size=pilot.MAX_PAD_VALUES),
                                              "buttons": st.lists(good_numbers, max_size=pilot.MAX_PAD_VALUES)}),
    "stop": st.booleans(), "next": st.booleans(), "start": st.booleans()})
messages = valid | near_valid | json_values | st.dictionaries(st.sampled_from([*FIELDS, "x"]), json_values, max_size=6)


def finite_number(x) -> bool:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return False
    try:
        return math.isfinite(float(x))
    except OverflowError:  # an integer past the largest float
        return False


def code(x) -> bool:
    return isinstance(x, str) and len(x) <= pilot.MAX_CODE


def listed(v, limit, each) -> bool:
    return isinstance(v, list) and len(v) <= limit and all(each(x) for x in v)


def allowed(message) -> bool:
    """The page's message shapes, restated: an object of some of the six fields, each of its type."""
    event = lambda e: isinstance(e, dict) and set(e) == {"code", "down"} and code(e["code"]) and \
        isinstance(e["down"], bool)
    pad = lambda p: p is None or (isinstance(p, dict) and set(p) == {"axes", "buttons"} and
                                  all(listed(p[k], pilot.MAX_PAD_VALUES, finite_number) for k in p))
    check = {"held": lambda v: listed(v, pilot.MAX_KEYS, code), "events": lambda v: listed(v, pilot.MAX_KEYS, event),
             "pad": pad, "stop": lambda v: isinstance(v, bool), "next": lambda v: isinstance(v, bool),
             "start": lambda v: isinstance(v, bool)}
    return isinstance(message, dict) and set(message) <= set(FIELDS) and all(check[k](v) for k, v in message.items())


def depth(value) -> int:
    if isinstance(value, (list, dict)):
        return 1 + max(map(depth, value.values() if isinstance(value, dict) else value), default=0)
    return 0


def verdict(text):
    """(the accepted message, None) or (None, the refusal's text); anything else raised fails the test."""
    try:
        return pilot.page_message(text), None
    except pilot.BadMessage as exc:
        return None, str(exc)


@FUZZ
@given(messages)
@example({"held": ["KeyW", "[[[[[[[[[[{{{{"], "events": [{"code": "}}]]\"", "down": True}]})  # brackets in strings
@example({"pad": {"axes": [10**400], "buttons": []}})
@example({"held": ["KeyW"]} | {"pad": None, "stop": True, "next": False})
@example({"stop": 1})
@example({"pad": {"axes": ["0.5"], "buttons": []}})
@example({"held": ["KeyW"] * (pilot.MAX_KEYS + 1)})
@example({"events": [{"code": "KeyW", "down": True}] * (pilot.MAX_KEYS + 1)})
@example({"pad": {"axes": [0.0] * (pilot.MAX_PAD_VALUES + 1), "buttons": []}})
@example({"held": []} | {"x": 1})
@example({"\n": None})  # a made-up field name is quoted, never printed raw
@example({"held": ["KeyW"], "a\u2028b" * 40: 1})
@example({"stop": "\r\u2028\x85"})
def test_a_json_message_is_accepted_exactly_when_it_has_an_allowed_shape(message):
    text = json.dumps(message)
    accepted, refusal = verdict(text)
    assert (accepted is not None) == (allowed(message) and len(text.encode()) <= pilot.MAX_MESSAGE_BYTES)
    if accepted is not None:  # what was said, and only that, as it was said
        assert accepted.model_fields_set == set(message)
        assert accepted.model_dump(include=set(message)) == message
    else:
        assert len(refusal.splitlines()) == 1


@FUZZ
@given(st.text(max_size=300) | st.binary(max_size=300) |
       st.text(alphabet='[]{}",:\\ 0123456789.eE-+truefalsnNaIiy', max_size=300) |
       st.builds(lambda n, inner: "[" * n + inner + "]" * n, st.integers(0, 3000), st.text(max_size=20)))
def test_any_frame_is_a_message_or_the_validator_s_own_refusal(data):
    accepted, refusal = verdict(data)
    if accepted is not None:
        assert isinstance(data, str) and allowed(json.loads(data))
    else:
        assert len(refusal.splitlines()) == 1


@FUZZ
@given(json_values)
def test_the_nesting_depth_is_found_without_parsing(value):
    assert pilot.nesting_depth(json.dumps(value)) == depth(value)
    deep = "[" * (pilot.MAX_DEPTH + 1) + "]" * (pilot.MAX_DEPTH + 1)
    assert verdict(deep)[1] == f"message: nested {pilot.MAX_DEPTH + 1} deep; at most {pilot.MAX_DEPTH}"


def test_the_size_limit_is_on_the_message_s_bytes():
    fill = lambda n: '{"held": ["KeyW"]' + " " * (n - len('{"held": ["KeyW"]}')) + "}"
    assert pilot.page_message(fill(pilot.MAX_MESSAGE_BYTES)).held == ["KeyW"]
    assert verdict(fill(pilot.MAX_MESSAGE_BYTES + 1))[1] == \
        f"message: {pilot.MAX_MESSAGE_BYTES + 1} bytes; at most {pilot.MAX_MESSAGE_BYTES}"
    wide = '{"held": ["' + "é" * 20 + '"]' + " " * (pilot.MAX_MESSAGE_BYTES - 50) + "}"  # 2 bytes a character
    assert len(wide) <= pilot.MAX_MESSAGE_BYTES < len(wide.encode())
    assert verdict(wide)[1].endswith(f"; at most {pilot.MAX_MESSAGE_BYTES}")


def test_a_hostile_message_at_the_size_limit_is_refused_in_one_pass():
    """The reader runs on the server's event loop: no message may hold it up (a scan that rescanned
    the rest of the text from every quote would take seconds on the first of these)."""
    import time

    n = pilot.MAX_MESSAGE_BYTES
    hostile = ['"' + '\\"' * (n // 2 - 1), '"\\' * (n // 2), '"' * n, "[" * n, '["' * (n // 2), '{"a":' * (n // 5)]
    start = time.perf_counter()
    for text in hostile:
        assert len(text.encode()) <= n and verdict(text)[1]
    assert time.perf_counter() - start < 2.0  # a choice: some hundred times what one pass takes
