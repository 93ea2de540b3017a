import numpy as np
import pytest

from core.spheretree import build_sphere_tree, ritter_spheres


class TestBuildSphereTree:
    @pytest.mark.parametrize("n", [1, 7, 10, 11, 333, 5000])
    def test_leaves_cover_every_point(self, n):
        pts = np.random.default_rng(n).normal(size=(n, 3)) * [0.05, 0.1, 0.02]
        tree = build_sphere_tree(pts, leaf_size=10)
        leaves = np.flatnonzero(tree.is_leaf)
        covered = np.zeros(len(tree.points), dtype=int)
        for i in leaves:
            seg = tree.points[tree.start[i] : tree.end[i]]
            assert np.all(np.linalg.norm(seg - tree.centers[i], axis=1) <= tree.radii[i] + 1e-12)
            covered[tree.start[i] : tree.end[i]] += 1
        assert np.all(covered == 1)  # every point in exactly one leaf
        sizes = (tree.end - tree.start)[leaves]
        assert sizes.max() <= 10 and sizes.min() >= 1
        assert len(leaves) <= max(1, 0.3 * n)  # leaves stay well filled
        # the points are a permutation of the input
        assert np.allclose(np.sort(tree.points, axis=0), np.sort(pts, axis=0))

    def test_every_node_bounds_its_points_and_children_partition(self):
        pts = np.random.default_rng(1).uniform(size=(800, 3))
        tree = build_sphere_tree(pts)
        for i in range(len(tree.radii)):
            seg = tree.points[tree.start[i] : tree.end[i]]
            assert np.all(np.linalg.norm(seg - tree.centers[i], axis=1) <= tree.radii[i] + 1e-12)
            left, right = tree.children[i]
            if left >= 0:
                assert tree.start[left] == tree.start[i] and tree.end[right] == tree.end[i]
                assert tree.end[left] == tree.start[right]

    def test_leaves_do_not_straddle_separate_surfaces(self):
        # two parallel faces 63 mm apart, unevenly sampled: no leaf may hold points of both
        rng = np.random.default_rng(2)
        a = np.c_[np.full(300, 0.0315), rng.uniform(-0.1, 0.1, (300, 2))]
        b = np.c_[np.full(100, -0.0315), rng.uniform(-0.1, 0.1, (100, 2))]
        tree = build_sphere_tree(np.r_[a, b])
        for i in np.flatnonzero(tree.is_leaf):
            x = tree.points[tree.start[i] : tree.end[i], 0]
            assert np.all(x > 0) or np.all(x < 0)

    def test_pca_split_separates_two_clusters(self):
        rng = np.random.default_rng(3)
        a = rng.normal(size=(60, 3)) * 0.01
        b = a + [1.0, 0.0, 0.0]
        tree = build_sphere_tree(np.r_[a, b], leaf_size=60)
        left, right = tree.children[0]
        xs = [tree.points[tree.start[c] : tree.end[c], 0] for c in (left, right)]
        assert (xs[0].max() < 0.5 < xs[1].min()) or (xs[1].max() < 0.5 < xs[0].min())

    def test_bad_input(self):
        with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
            build_sphere_tree(np.zeros((0, 3)))
        with pytest.raises(ValueError, match="leaf_size"):
            build_sphere_tree(np.zeros((5, 3)), leaf_size=1)
        cloud = np.random.default_rng(0).random((50, 3))
        cloud[[3, 17], 1] = [np.nan, np.inf]  # was LinAlgError "Eigenvalues did not converge"
        with pytest.raises(ValueError, match=r"2 of the 50 points are not finite \(nan or inf\)"):
            build_sphere_tree(cloud)


def test_ritter_sphere_is_tight_for_a_segment():
    pts = np.array([[0.0, 0, 0], [2.0, 0, 0], [1.0, 0.1, 0]])
    c, r = ritter_spheres(pts, np.array([0]), np.array([3]))
    assert r[0] == pytest.approx(1.0, abs=0.01)
    assert c[0] == pytest.approx([1.0, 0, 0], abs=0.01)
