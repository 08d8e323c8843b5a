"""app.api.negotiation: the one Accept parser, negotiate() (RFC 9110) and wants_geojson().

The expectations are the behaviour of the two parsers this module replaced (app.api.sparql's
and app.api.features'), odd corners included: they are pinned here so that a change to them is
a decision, not an accident.
"""

import pytest

from app.api.negotiation import MediaRange, media_ranges, negotiate, wants_geojson
from app.api.sparql import GRAPHS, SOLUTIONS

# A small offer list whose media types and names are one to one.
OFFERS = [("text/turtle", "turtle"), ("application/ld+json", "jsonld"), ("text/plain", "ntriples")]


def test_media_ranges_lower_case_and_default_to_everything():
    assert media_ranges("Text/Turtle;q=0.5, bogus, */*") == [
        MediaRange("text", "turtle", 0.5),
        MediaRange("*", "*", 1.0),
    ]
    assert media_ranges(None) == media_ranges("") == [MediaRange("*", "*", 1.0)]
    # A header that is there but names nothing is no wildcard.
    assert media_ranges(",") == [] and media_ranges("garbage") == []
    assert media_ranges("a/b;q=x") == [MediaRange("a", "b", 0.0)]
    # A parameter named with spaces and in capitals is still q; the last q stands.
    assert media_ranges("text/plain; Q = 0.3") == [MediaRange("text", "plain", 0.3)]
    assert media_ranges("text/plain;q=0.5;q=0") == [MediaRange("text", "plain", 0.0)]


@pytest.mark.parametrize(
    ("accept", "chosen"),
    [
        ("text/turtle;q=0.5, application/ld+json", "jsonld"),
        ("application/ld+json;q=2, text/turtle", "jsonld"),  # q above 1 is taken as given
        ("application/ld+json; Q = 0.3, text/plain;q=0.2", "jsonld"),
        ("text/turtle; charset=utf-8", "turtle"),
        ("TEXT/Turtle", "turtle"),
        # Equal q: the offer that comes first.
        ("application/ld+json, text/turtle", "turtle"),
    ],
)
def test_negotiate_follows_q_values(accept, chosen):
    assert negotiate(accept, OFFERS) == chosen


@pytest.mark.parametrize(
    ("accept", "chosen"),
    [
        ("*/*", "turtle"),
        ("", "turtle"),
        (None, "turtle"),
        ("*/*;q=0.1, application/ld+json", "jsonld"),
        ("application/*", "jsonld"),
        ("text/*", "turtle"),
        # The most specific range decides an offer's q, even when a wider one weighs more.
        ("text/*;q=0.1, text/turtle;q=0", "ntriples"),
        ("*/*;q=0.5, text/turtle;q=0.4", "jsonld"),
        ("text/*;q=0.4, */*;q=0.9", "jsonld"),
    ],
)
def test_negotiate_takes_the_most_specific_wildcard(accept, chosen):
    assert negotiate(accept, OFFERS) == chosen


@pytest.mark.parametrize(
    "accept",
    ["text/turtle;q=0", "*/*;q=0", "text/turtle;q=-1", "text/turtle;q=0.5;q=0", "text/*;q=0"],
)
def test_negotiate_refuses_at_q_0(accept):
    assert negotiate(accept, [("text/turtle", "turtle")]) is None


def test_q_0_refuses_a_media_type_not_a_format():
    # text/turtle is refused, but application/x-turtle (the same format) comes in by */*.
    assert negotiate("text/turtle;q=0, */*", OFFERS) == "jsonld"
    assert negotiate("text/turtle;q=0, */*", GRAPHS) == "turtle"
    assert negotiate("text/turtle, */*;q=0", OFFERS) == "turtle"


@pytest.mark.parametrize(
    "accept",
    [
        "garbage",  # no "/": no range, and no default either
        ",",
        ";;,",
        "text / turtle",  # spaces around "/" make another type
        "text/turtle;q=abc",  # a q that is no number is 0
        "text/turtle;q=inf",  # and so is one that is not finite
        "text/turtle;q=nan",
    ],
)
def test_negotiate_on_malformed_headers(accept):
    assert negotiate(accept, OFFERS) is None


def test_negotiate_with_the_sparql_offers():
    assert negotiate("*/*", SOLUTIONS) == "json"
    assert negotiate("text/*", SOLUTIONS) == "xml"  # text/xml is offered before text/csv
    assert negotiate("text/turtle", SOLUTIONS) is None
    assert negotiate("application/*", GRAPHS) == "turtle"  # application/x-turtle
    assert negotiate("text/*;q=0.1, text/turtle;q=0", GRAPHS) == "ntriples"


@pytest.mark.parametrize(
    ("accept", "wanted"),
    [
        ("application/geo+json", True),
        ("application/geo+json, */*", True),
        ("*/*;q=0.9, application/geo+json", True),
        ("application/geo+json;q=0.5, */*;q=0.5", True),  # named beats a wildcard of its weight
        ("application/geo+json;q=0.9, application/*;q=0.9", True),
        ("text/html, application/geo+json;q=0.1", True),  # only JSON and its wildcards compete
        ("text/*, application/geo+json;q=0.1", True),
        ("*/json, application/geo+json;q=0.5", True),
        ("application/geo+json;q=0.5, */*", False),
        ("application/geo+json;q=0.9, application/*", False),
        ("*/*", False),
        ("application/*", False),
        ("", False),
        (None, False),
    ],
)
def test_wants_geojson_only_when_named_above_the_wildcards(accept, wanted):
    assert wants_geojson(accept) is wanted


@pytest.mark.parametrize(
    ("accept", "wanted"),
    [
        ("application/geo+json, application/json", False),  # JSON wins a tie
        ("application/geo+json;q=1, application/json;q=0.9", True),
        ("application/json;q=0, application/geo+json;q=0.1", True),
        ("application/geo+json;q=2, application/json", True),
        ("application/geo+json;q=0.2, application/geo+json;q=0.8, application/json;q=0.5", True),
    ],
)
def test_wants_geojson_against_json(accept, wanted):
    assert wants_geojson(accept) is wanted


@pytest.mark.parametrize(
    "accept",
    [
        "application/geo+json;q=0",
        "application/geo+json;q=0, */*",
        "application/geo+json;q=0.5;q=0",
        "application/geo+json;q=-1",
    ],
)
def test_wants_geojson_not_at_q_0(accept):
    assert wants_geojson(accept) is False


@pytest.mark.parametrize(
    ("accept", "wanted"),
    [
        ("geo+json", False),
        ("application/geo+json/x", False),
        ("application / geo+json", False),
        (",", False),
        ("application/geo+json;q=abc", False),
        ("application/geo+json;q=nan", False),
        # Unlike negotiate(), wants_geojson() compares an infinite q as it is.
        ("application/geo+json;q=inf", True),
        ("application/geo+json, application/json;q=inf", False),
        ("application/geo+json, */*;q=inf", False),
    ],
)
def test_wants_geojson_on_malformed_headers(accept, wanted):
    assert wants_geojson(accept) is wanted
