"""The plugin author's own test: coalform's conformance suite on the plugin."""

from coalform_greedy import GreedyClaim

from coalform.testing import check_algorithm


def test_conformance() -> None:
    check_algorithm(GreedyClaim)  # raises ConformanceError listing every failed check


def test_conformance_through_the_registry() -> None:
    check_algorithm("greedy-claim", params={"order": "index"}, checks=["valid", "reproducible"])
