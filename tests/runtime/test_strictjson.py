"""The strict JSON parser both servers read requests with: what the standard library
reads, except repeated keys and NaN/Infinity, refused with one exception that says
which."""
import json

import pytest

from momdp_gen.runtime import strictjson


@pytest.mark.parametrize("text", ['{"a": 1, "b": [1, 2.5, {"c": null}]}', "[]", '"x"', "-0.0", '{"": true}',
                                  '{"a": {"a": 1}}', '[{"k": 1}, {"k": 2}]', b'{"bytes": "\\u00e9"}'])
def test_valid_json_reads_as_the_standard_library_reads_it(text):
    assert strictjson.loads(text) == json.loads(text)


@pytest.mark.parametrize("text, key", [('{"a": 1, "a": 2}', "a"), ('{"a": 1, "b": 2, "b": 3, "a": 4}', "a"),
                                       ('[{"x": {"y": 1, "y": 1}}]', "y"), (b'{"\\u00e9": 1, "\\u00e9": 2}', "é")])
def test_a_repeated_key_is_refused_and_named(text, key):
    with pytest.raises(strictjson.Refused) as err:
        strictjson.loads(text)
    assert (err.value.key, err.value.constant) == (key, None)
    assert isinstance(err.value, ValueError) and str(err.value) == "a key is given twice in a JSON object"


@pytest.mark.parametrize("name", ["NaN", "Infinity", "-Infinity"])
def test_non_finite_constants_are_refused_and_named(name):
    with pytest.raises(strictjson.Refused) as err:
        strictjson.loads(f'{{"step": [1, {name}]}}')
    assert (err.value.key, err.value.constant) == (None, name)
    assert str(err.value) == f"{name} is not a JSON number"


def test_other_errors_are_the_standard_librarys():
    with pytest.raises(json.JSONDecodeError):
        strictjson.loads("{not json")
    with pytest.raises(RecursionError):
        strictjson.loads("[" * 100_000)
    with pytest.raises(UnicodeDecodeError):
        strictjson.loads(b'{"a": "\xff"}')


def test_a_repeat_among_many_keys_is_found_in_linear_time():
    pairs = ", ".join(f'"k{i}": {i}' for i in range(200_000))
    with pytest.raises(strictjson.Refused) as err:
        strictjson.loads("{" + pairs + ', "k7": 0}')
    assert err.value.key == "k7"
