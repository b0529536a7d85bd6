from __future__ import annotations

import numpy as np
import pytest

from fleet.core.certificate import mu2
from fleet.core.graph import Edge, FormationGraph, GraphError


def example2_graph() -> FormationGraph:
    return FormationGraph.build(
        "r",
        ["v1", "v2", "v3"],
        [
            Edge("r", "v3", (3, -3)),
            Edge("r", "v2", (3, 3), share=(1, 0, 1)),
            Edge("v3", "v2", (0, 6), share=(0, 1, 0)),
            Edge("v2", "v1", (-3, -3)),
        ],
    )


def test_laplacian_of_example2_is_equation_22() -> None:
    graph = example2_graph()
    np.testing.assert_array_equal(graph.laplacian(), [[1, -1, 0, 0], [0, 2, -1, -1], [0, 0, 1, -1], [0, 0, 0, 0]])
    assert graph.vertex_names == ("v1", "v2", "v3", "r")
    np.testing.assert_array_equal(graph.in_degree(), [1, 2, 1])
    assert mu2(graph) == pytest.approx(-2.0)
    assert graph.depth == (3, 2, 1)
    assert [list(level) for level in graph.levels()] == [[2], [1], [0]]
    np.testing.assert_allclose(graph.formation_offsets(), [[0, 0], [-3, -3], [-3, 3]])


def test_weighted_laplacian_and_mu2() -> None:
    graph = FormationGraph.build("r", ["a", "b"], [Edge("r", "a", weight=0.5), Edge("a", "b", weight=2.5), Edge("r", "b", weight=1.0, share=(0, 0, 0))])
    assert mu2(graph) == pytest.approx(-3.5)
    np.testing.assert_array_equal(graph.laplacian()[1], [-2.5, 3.5, -1.0])


@pytest.mark.parametrize(
    "vehicles, edges, where, fragment",
    [
        (["a"], [Edge("r", "x")], "edges[0].follower", "unknown vehicle 'x'"),
        (["a"], [Edge("q", "a")], "edges[0].leader", "unknown vehicle 'q'"),
        (["a"], [Edge("r", "a"), Edge("a", "a")], "edges[1]", "self-loop a->a"),
        (["a", "b", "c"], [Edge("r", "a"), Edge("a", "b"), Edge("b", "c"), Edge("c", "a", share=(0, 0, 0))], "edges", "cycle a -> b -> c -> a"),
        (["a", "b"], [Edge("r", "a")], "edges", "b cannot be reached from the reference 'r'"),
        (["a"], [Edge("r", "a", share=(0.5, 1, 1))], "edges", "shares of x over its incoming edges (r->a) sum to 0.5"),
        (["a"], [Edge("r", "a", weight=0.0)], "edges[0].weight", "must be a finite number > 0"),
        (["a"], [Edge("r", "a", weight=-1.0)], "edges[0].weight", "must be a finite number > 0"),
        (["a", "a"], [Edge("r", "a")], "vehicles[1].name", "duplicate vehicle name 'a'"),
        (["r"], [Edge("r", "r")], "vehicles[0].name", "reference vehicle's name"),
        (["a"], [Edge("r", "a"), Edge("r", "a")], "edges[1]", "duplicate edge r->a"),
    ],
)
def test_invalid_graphs_name_the_problem(vehicles: list[str], edges: list[Edge], where: str, fragment: str) -> None:
    with pytest.raises(GraphError) as caught:
        FormationGraph.build("r", vehicles, edges)
    assert caught.value.where == where
    assert fragment in caught.value.message


def test_depths_of_a_large_binary_tree_listed_leaves_first() -> None:
    n = 3000
    edges = [Edge("r" if k == 1 else f"v{k // 2}", f"v{k}") for k in range(1, n + 1)]
    graph = FormationGraph.build("r", [f"v{k}" for k in range(n, 0, -1)], edges)
    depth = dict(zip(graph.vehicles, graph.depth))
    assert all(depth[f"v{k}"] == int(np.log2(k)) + 1 for k in range(1, n + 1))


def test_formation_offsets_of_a_big_tree_are_one_pass_and_match_the_definition() -> None:
    """o_i = sum_k S_ki (o_k - d_ki), checked edge by edge on a generated 300-vehicle tree."""
    from fleet.deploy.generate import tree_config

    graph = tree_config(300).graph
    offsets = graph.formation_offsets()
    a = graph.arrays
    ideal = np.vstack([offsets, np.zeros((1, 2))])  # the reference at the origin
    expected = np.zeros_like(offsets)
    np.add.at(expected, a.follower, a.share[:, :2] * (ideal[a.leader] - a.offset))
    assert np.allclose(offsets, expected, atol=1e-12)
    offsets[0] = 99.0  # a copy: the graph's own stays as it was
    assert graph.formation_offsets()[0, 0] != 99.0
