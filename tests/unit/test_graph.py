import numpy as np
import pytest

from swarm.core.errors import GraphError
from swarm.core.graph import Graph, paper_graph, spanning_tree_graph


def test_paper_matrices_exactly_as_printed():
    g = paper_graph()
    np.testing.assert_array_equal(g.degree, np.diag([1, 0, 1, 1]))
    np.testing.assert_array_equal(
        g.laplacian, [[1, 0, -1, 0], [0, 0, 0, 0], [0, -1, 1, 0], [0, 0, -1, 1]]
    )
    np.testing.assert_array_equal(
        g.h_matrix, [[2, 0, -1, 0], [0, 1, 0, 0], [0, -1, 1, 0], [0, 0, -1, 1]]
    )
    assert np.linalg.matrix_rank(g.h_matrix) == 4
    assert g.unreachable_from_leader() == []
    assert g.is_dag()
    assert g.in_neighbours(0) == [2] and g.in_neighbours(1) == []


def test_singular_h_names_the_unreachable_agents():
    g = Graph(paper_graph().adjacency, np.array([1.0, 0, 0, 0]))
    assert abs(np.linalg.det(g.h_matrix)) < 1e-12
    with pytest.raises(GraphError, match=r"agent\(s\) 2, 3, 4 are not reachable"):
        g.require_leader_reaches_all()


@pytest.mark.parametrize(
    "adj, pin, match",
    [
        ([[0, 1, 0]], [1], "square"),
        ([[0, -1], [0, 0]], [1, 0], "negative"),
        ([[1, 0], [0, 0]], [1, 0], "diagonal"),
        ([[0, np.nan], [0, 0]], [1, 0], "non-finite"),
        ([[0, 1], [1, 0]], [1], "pinning must have 2"),
    ],
)
def test_bad_graphs_are_rejected_with_reason(adj, pin, match):
    with pytest.raises(GraphError, match=match):
        Graph(np.array(adj, dtype=float), np.array(pin, dtype=float))


def test_generated_graphs_have_spanning_tree():
    for n in (1, 8, 64):
        g = spanning_tree_graph(n, np.random.default_rng(n), extra_edges=n // 2)
        assert g.unreachable_from_leader() == []
        assert np.linalg.matrix_rank(g.h_matrix) == n
