"""Shared helpers of the bad-input tests: edit a valid document at a path, check the refusal."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

import pytest

from fg_motioncomm.errors import InputError


def _parent(d: Any, path: list) -> Any:
    for key in path[:-1]:
        d = d[key]
    return d


def set_at(path: list, value: Any) -> Callable[[Any], Any]:
    """An edit that sets ``d[path[0]]...[path[-1]] = value`` in place (and returns ``d``)."""

    def edit(d: Any) -> Any:
        _parent(d, path)[path[-1]] = value
        return d

    return edit


def delete_at(path: list) -> Callable[[Any], Any]:
    """An edit that deletes ``d[path[0]]...[path[-1]]`` in place (and returns ``d``)."""

    def edit(d: Any) -> Any:
        del _parent(d, path)[path[-1]]
        return d

    return edit


def assert_refused(parse: Callable[[Any], Any], d: Any, fragments: Iterable[str], prefix: str = "") -> None:
    """``parse(d)`` raises an InputError of one line that starts with ``prefix`` and holds every fragment."""
    with pytest.raises(InputError) as err:
        parse(d)
    message = str(err.value)
    assert "\n" not in message
    assert message.startswith(prefix)
    for fragment in fragments:
        assert fragment in message, (fragment, message)
