import warnings

import numpy as np
import pytest
import trimesh
from scipy.spatial import Delaunay
from scipy.spatial.transform import Rotation

from core.catalog import CatalogError, CatalogWarning, load_catalog, rest_rotation
from core.config import load_config


def write_catalog(tmp_path, entries, meshes):
    (tmp_path / "meshes").mkdir(exist_ok=True)
    for name, mesh in meshes.items():
        if isinstance(mesh, bytes):
            (tmp_path / "meshes" / name).write_bytes(mesh)
        else:
            mesh.export(tmp_path / "meshes" / name)
    lines = ["objects:"]
    for e in entries:
        lines.append(f"  - id: {e['id']}")
        for k, v in e.items():
            if k != "id":
                lines.append(f"    {k}: {v}")
    (tmp_path / "catalog.yaml").write_text("\n".join(lines) + "\n")
    return tmp_path / "catalog.yaml"


def box(x, y, z):
    return trimesh.creation.box(extents=(x, y, z)).apply_translation((0, 0, z / 2))


class TestShippedSets:
    def test_printed_set(self, printed, config):
        assert printed.ids == ["support", "vase_1", "vase_2", "duck_1", "duck_2", "l_1", "l_2"]
        for obj in printed.objects.values():
            assert obj.watertight and obj.volume > 0
            assert obj.grasp.generated and 0 < obj.grasp.width <= config.gripper.max_opening
            # top-down: the tcp approach axis points down the object's z
            assert obj.grasp.T_obj_tcp[:3, 2] == pytest.approx([0, 0, -1])
        # vases stand above the 101.6 mm rim
        assert printed["vase_1"].extents[2] > config.container.inner[2]

    def test_every_shipped_grasp_leaves_the_hand_room_to_let_go(self, printed, ycb, config):
        """The jaws must open release_opening past the grasp within the stroke; the mug (78 mm
        across, 80 mm stroke) is therefore grasped on its rim, a given grasp on the 4 mm wall."""
        for catalog in (printed, ycb):
            for obj in catalog.objects.values():
                assert obj.grasp.width + config.execution.release_opening <= config.gripper.max_opening, obj.id
        mug = ycb["mug"]
        assert not mug.grasp.generated and mug.grasp.width < 0.01
        tcp = mug.grasp.T_obj_tcp[:3, 3]
        rim = mug.cloud[mug.cloud[:, 2] > mug.cloud[:, 2].max() - 0.001]  # the top ring: no handle there
        centre = (rim[:, :2].min(axis=0) + rim[:, :2].max(axis=0)) / 2
        assert np.linalg.norm(tcp[:2] - centre) == pytest.approx(0.037, abs=0.0015)  # the wall's middle radius

    def test_ycb_extents_match_published_sizes(self, ycb):
        def size(oid):
            m = ycb[oid].mesh
            return np.sort(np.asarray(m.bounding_box_oriented.primitive.extents))[::-1] * 1000

        assert size("tomato_soup_can") == pytest.approx([102, 67, 67], abs=1.5)
        assert size("pudding_box") == pytest.approx([113, 90, 38], abs=1.5)
        assert size("gelatin_box") == pytest.approx([89, 73, 30], abs=1.5)
        assert size("orange") == pytest.approx([72, 72, 72], abs=1.5)
        assert size("banana")[0] == pytest.approx(198, abs=3)

    def test_unknown_id_lists_known_ones(self, printed):
        with pytest.raises(KeyError, match=r"unknown object id\(s\) teapot.*known ids: support, vase_1"):
            printed.resolve(["support", "teapot"])


class TestGeneratedGrasp:
    def test_grasp_crosses_the_narrowest_extent_through_the_centroid(self, tmp_path):
        # a 100 x 40 x 30 box, off-centre and yawed by 30 degrees like a scanned mesh
        m = box(0.10, 0.04, 0.03)
        T = trimesh.transformations.rotation_matrix(np.radians(30), (0, 0, 1))
        T[:3, 3] = (0.02, -0.01, 0)
        m.apply_transform(T)
        cat = load_catalog(
            write_catalog(tmp_path, [{"id": "b", "mesh": "meshes/b.stl", "mass": 0.1, "friction": 0.5}], {"b.stl": m})
        )
        g = cat["b"].grasp
        assert g.generated
        assert g.width == pytest.approx(0.04, abs=0.002)
        jaw = g.T_obj_tcp[:3, 1]
        assert abs(jaw @ np.array([-np.sin(np.radians(30)), np.cos(np.radians(30)), 0])) == pytest.approx(1, abs=0.01)
        assert g.T_obj_tcp[:2, 3] == pytest.approx([0.02, -0.01], abs=0.002)

    def test_an_object_its_mesh_frame_tips_over_is_grasped_from_above_as_it_rests(self, tmp_path):
        # a 100 x 40 x 30 box turned 20 degrees about x in its mesh frame: set down so, it falls
        # back onto its 100 x 40 face; its grasp must come down along that face's normal
        m = box(0.10, 0.04, 0.03)
        m.apply_transform(trimesh.transformations.rotation_matrix(np.radians(20), (1, 0, 0)))
        cat = load_catalog(
            write_catalog(tmp_path, [{"id": "b", "mesh": "meshes/b.stl", "mass": 0.1, "friction": 0.5}], {"b.stl": m})
        )
        g = cat["b"].grasp
        face_down = -np.array([0.0, -np.sin(np.radians(20)), np.cos(np.radians(20))])
        assert g.T_obj_tcp[:3, 2] @ face_down == pytest.approx(1, abs=1e-3)
        assert g.width == pytest.approx(0.04, abs=0.002)  # still across the narrowest extent
        # the upright box of the test above keeps its exactly vertical grasp
        (tmp_path / "up").mkdir()
        upright = load_catalog(
            write_catalog(
                tmp_path / "up",
                [{"id": "b", "mesh": "meshes/b.stl", "mass": 0.1, "friction": 0.5}],
                {"b.stl": box(0.10, 0.04, 0.03)},
            )
        )
        assert upright["b"].grasp.T_obj_tcp[:3, 2] == pytest.approx([0, 0, -1], abs=1e-9)

    def test_a_cube_on_its_corner_is_grasped_as_it_falls_onto_a_face(self, tmp_path):
        # one lowest vertex spans no area: balanced, but no stand (it read as standing)
        m = trimesh.creation.box(extents=(0.05, 0.05, 0.05))
        down = Rotation.align_vectors([[0, 0, -1.0]], [np.ones(3) / np.sqrt(3)])[0].as_matrix()
        m.apply_transform(np.r_[np.c_[down, np.zeros(3)], [[0, 0, 0, 1]]])
        cat = load_catalog(
            write_catalog(tmp_path, [{"id": "c", "mesh": "meshes/c.stl", "mass": 0.1, "friction": 0.5}], {"c.stl": m})
        )
        approach = cat["c"].grasp.T_obj_tcp[:3, 2]
        # along one of the cube's face normals, which in its mesh frame are the columns of `down`
        assert np.abs(down.T @ approach).max() == pytest.approx(1, abs=1e-3)
        assert np.degrees(np.arccos(-approach[2])) == pytest.approx(54.7, abs=0.5)

    def test_a_centre_of_mass_outside_the_hull_gives_the_mesh_frame_at_once(self):
        # trimesh's stable poses redraw such a centre until it lies inside: for ever
        m = trimesh.creation.box(extents=(0.06, 0.04, 0.04))
        m.apply_transform(trimesh.transformations.rotation_matrix(np.radians(20), (1, 0, 0)))
        assert np.array_equal(rest_rotation(m, np.array([0.2, 0.0, 0.0])), np.eye(3))

    def test_the_ycb_banana_is_grasped_as_it_rests_on_its_arc(self, ycb):
        # its mesh frame lies flat with the centre of mass 1.1 mm outside the arc it rests on
        # (it rolls about 12 deg when let go); in the pose its grasp holds vertical, it stands
        banana = ycb["banana"]
        approach = banana.grasp.T_obj_tcp[:3, 2]
        assert np.degrees(np.arccos(-approach[2])) == pytest.approx(12.3, abs=1.0)
        hull = np.asarray(banana.mesh.convex_hull.vertices)
        down = hull @ approach  # heights below the tcp, along the approach
        low = hull[down >= down.max() - 0.002]
        e1 = np.cross(approach, [1.0, 0, 0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(approach, e1)
        plane = np.c_[low @ e1, low @ e2]
        com = np.asarray(banana.mesh.center_mass)
        assert Delaunay(plane).find_simplex([com @ e1, com @ e2]) >= 0

    def test_given_grasp_is_kept(self, tmp_path):
        entry = {
            "id": "b",
            "mesh": "meshes/b.stl",
            "mass": 0.1,
            "friction": 0.5,
            "grasp": "{xyz: [0, 0, 0.02], rpy: [3.14159265, 0, 0], width: 0.05}",
        }
        cat = load_catalog(write_catalog(tmp_path, [entry], {"b.stl": box(0.05, 0.05, 0.05)}))
        g = cat["b"].grasp
        assert not g.generated and g.width == 0.05 and g.T_obj_tcp[2, 3] == pytest.approx(0.02)
        assert np.array_equal(cat["b"].rest, np.eye(3))  # set down as its mesh stands, whatever the grasp


class TestConfig:
    def test_without_a_config_a_catalog_loads_as_the_cli_loads_it(self, tmp_path):
        # the CLI reads config/default.yaml when given none; a script calling load_catalog(path)
        # must get the same clouds and grasps, or it plans different episodes
        entry = {"id": "b", "mesh": "meshes/b.stl", "mass": 0.1, "friction": 0.5}
        path = write_catalog(tmp_path, [entry], {"b.stl": box(0.06, 0.04, 0.03)})
        alone, with_config = load_catalog(path)["b"], load_catalog(path, load_config())["b"]
        assert np.array_equal(alone.cloud, with_config.cloud)
        assert np.array_equal(alone.grasp.T_obj_tcp, with_config.grasp.T_obj_tcp)

    def test_the_config_sets_cloud_spacing_gripper_and_container(self, tmp_path):
        entry = {"id": "b", "mesh": "meshes/b.stl", "mass": 0.1, "friction": 0.5}
        path = write_catalog(tmp_path, [entry], {"b.stl": box(0.06, 0.04, 0.03)})
        base = load_config()
        coarse = base.model_copy(update={"geometry": base.geometry.model_copy(update={"cloud_spacing": 0.008})})
        assert len(load_catalog(path, coarse)["b"].cloud) < len(load_catalog(path)["b"].cloud) / 2
        narrow = base.model_copy(update={"gripper": base.gripper.model_copy(update={"max_opening": 0.03})})
        with pytest.raises(
            CatalogError, match=r"object 'b'.*narrowest horizontal extent \(40.0 mm\) exceeds .* 30.0 mm"
        ):
            load_catalog(path, narrow)
        small = base.model_copy(update={"container": base.container.model_copy(update={"inner": (0.02, 0.3, 0.1)})})
        with pytest.raises(
            CatalogError, match=r"object 'b'.*larger than the container less the 4 mm .*: 12 x 292 x 105 mm"
        ):
            load_catalog(path, small)


class TestCatalogErrors:
    def test_missing_mesh_names_the_entry(self, tmp_path):
        path = write_catalog(tmp_path, [{"id": "ghost", "mesh": "meshes/ghost.stl", "mass": 1, "friction": 1}], {})
        with pytest.raises(CatalogError, match=r"object 'ghost' \(entry 1\): mesh file not found"):
            load_catalog(path)

    def test_unreadable_mesh(self, tmp_path):
        path = write_catalog(
            tmp_path,
            [{"id": "junk", "mesh": "meshes/junk.stl", "mass": 1, "friction": 1}],
            {"junk.stl": b"this is not a mesh"},
        )
        with pytest.raises(CatalogError, match=r"object 'junk'.*(cannot read|no triangles)"):
            load_catalog(path)

    def test_object_larger_than_container(self, tmp_path):
        path = write_catalog(
            tmp_path,
            [{"id": "big", "mesh": "meshes/big.stl", "mass": 1, "friction": 1}],
            {"big.stl": box(0.2, 0.2, 0.05)},
        )
        with pytest.raises(CatalogError, match=r"object 'big'.*larger than the container"):
            load_catalog(path)

    def test_jaw_width_beyond_opening(self, tmp_path):
        entry = {
            "id": "wide",
            "mesh": "meshes/w.stl",
            "mass": 1,
            "friction": 1,
            "grasp": "{xyz: [0, 0, 0.02], rpy: [3.14159265, 0, 0], width: 0.12}",
        }
        path = write_catalog(tmp_path, [entry], {"w.stl": box(0.05, 0.05, 0.05)})
        with pytest.raises(CatalogError, match=r"object 'wide'.*grasp width 120.0 mm exceeds"):
            load_catalog(path)

    def test_no_graspable_extent(self, tmp_path):
        path = write_catalog(
            tmp_path,
            [{"id": "slab", "mesh": "meshes/s.stl", "mass": 1, "friction": 1}],
            {"s.stl": box(0.14, 0.12, 0.02)},
        )
        with pytest.raises(CatalogError, match=r"object 'slab'.*no top-down grasp"):
            load_catalog(path)

    def test_bad_field(self, tmp_path):
        path = write_catalog(
            tmp_path,
            [{"id": "neg", "mesh": "meshes/n.stl", "mass": -2, "friction": 1}],
            {"n.stl": box(0.05, 0.05, 0.05)},
        )
        with pytest.raises(CatalogError, match=r"object 'neg'.*'mass'"):
            load_catalog(path)

    def test_non_watertight_mesh_loads_with_a_warning(self, tmp_path):
        m = box(0.05, 0.05, 0.05)
        m.update_faces(np.arange(len(m.faces)) != 0)  # knock a triangle out
        path = write_catalog(tmp_path, [{"id": "open", "mesh": "meshes/o.stl", "mass": 1, "friction": 1}], {"o.stl": m})
        with pytest.warns(CatalogWarning, match="not watertight"):
            cat = load_catalog(path)
        assert cat["open"].volume == pytest.approx(0.05**3, rel=0.15)
        assert not cat["open"].watertight

    def test_a_flat_or_degenerate_mesh_is_named(self, tmp_path):
        flat = trimesh.Trimesh(
            vertices=[[0, 0, 0], [0.04, 0, 0], [0.04, 0.04, 0], [0, 0.04, 0]], faces=[[0, 1, 2], [0, 2, 3]]
        )
        path = write_catalog(
            tmp_path, [{"id": "sheet", "mesh": "meshes/f.stl", "mass": 1, "friction": 1}], {"f.stl": flat}
        )
        with pytest.raises(CatalogError, match=r"object 'sheet'.*flat or degenerate \(40\.0 x 40\.0 x 0\.0 mm"):
            load_catalog(path)

    def test_an_object_too_low_for_a_generated_grasp_says_so(self, tmp_path):
        path = write_catalog(
            tmp_path,
            [{"id": "plate", "mesh": "meshes/p.stl", "mass": 1, "friction": 1}],
            {"p.stl": box(0.06, 0.05, 0.004)},
        )
        with pytest.raises(CatalogError, match=r"object 'plate'.*the object is 4\.0 mm tall.*fingertips 8 mm above"):
            load_catalog(path)

    def test_an_object_that_cannot_stand_below_the_rim_stops_loading(self, tmp_path):
        # 140 mm tall and 30 mm wide fits the sorted box test lying down, but a top-down grasp
        # tilts it 45 degrees at most: (140 + 30) / sqrt(2) = 120 mm against the 105 mm limit
        path = write_catalog(
            tmp_path,
            [{"id": "rod", "mesh": "meshes/r.stl", "mass": 1, "friction": 1}],
            {"r.stl": box(0.03, 0.03, 0.14)},
        )
        with pytest.raises(CatalogError, match=r"object 'rod'.*stands 120 mm tall at the least.*limit of 105 mm"):
            load_catalog(path)
        # lying on its side, with a grasp that approaches it from above that way, it loads
        entry = {
            "id": "rod",
            "mesh": "meshes/r.stl",
            "mass": 1,
            "friction": 1,
            "grasp": "{xyz: [0, 0, 0.07], rpy: [0, -1.5707963, 0], width: 0.03}",
        }
        assert load_catalog(write_catalog(tmp_path, [entry], {})).objects["rod"].grasp.width == 0.03

    @pytest.mark.parametrize(
        ("field", "value", "message"),
        [
            ("mass", ".inf", r"'mass': Input should be a finite number"),
            ("scale", ".nan", r"'scale': Input should be a finite number"),
            ("grasp", "{xyz: [.nan, 0, 0.02], rpy: [3.14159265, 0, 0], width: 0.05}", r"'grasp\.xyz\.0'"),
            ("grasp", "{xyz: [0, 0, 0.02], rpy: [3.14159265, 0, 0], width: 0}", r"'grasp\.width'.*greater than 0"),
            # grams: the sim's 120 kg box failed as a "grasp failure" that named nothing
            ("mass", "120", r"'mass': Value error, 120 kg is more than the arm's 3 kg payload \(mass is in kg"),
            ("mass", "true", r"'mass': Input should be a valid number"),  # not 1 kg
            # a friction grip holds nothing without friction (it was "placed" in kinematic mode)
            ("friction", "0", r"'friction': Input should be greater than 0"),
            # quoted numbers are slips, as the object's own numbers are
            ("grasp", "{xyz: [0, 0, '0.02'], rpy: [3.14159265, 0, 0], width: 0.05}", r"'grasp\.xyz\.2'.*valid number"),
            ("grasp", "{xyz: [0, 0, 0.02], rpy: [3.14159265, 0, 0], width: '0.05'}", r"'grasp\.width'.*valid number"),
        ],
    )
    def test_values_that_can_never_work_are_refused_by_key(self, tmp_path, field, value, message):
        entry = {"id": "cube", "mesh": "meshes/c.stl", "mass": 1, "friction": 1, field: value}
        path = write_catalog(tmp_path, [entry], {"c.stl": box(0.05, 0.05, 0.05)})
        with pytest.raises(CatalogError, match=rf"object 'cube'.*{message}"):
            load_catalog(path)

    def test_a_key_beside_objects_is_refused_by_name(self, tmp_path):
        # a grasp dedented out of its object was dropped unseen and a generated one used
        path = write_catalog(
            tmp_path,
            [{"id": "cube", "mesh": "meshes/c.stl", "mass": 1, "friction": 1}],
            {"c.stl": box(0.05, 0.05, 0.05)},
        )
        path.write_text(path.read_text() + "grasp:\n  xyz: [0, 0, 0.02]\n  rpy: [3.14159265, 0, 0]\n  width: 0.05\n")
        with pytest.raises(CatalogError, match=r"unknown top-level key 'grasp': a catalog holds only 'objects:'"):
            load_catalog(path)

    @pytest.mark.parametrize(
        ("object_id", "refused"),
        [
            ('"a, b"', r"object 'a, b'.*'id': String should match pattern"),
            ('".."', r"object '\.\.'.*'\.\.' is no id: a URL path names an object"),
        ],
    )
    def test_an_id_an_order_could_not_name_is_refused(self, tmp_path, object_id, refused):
        path = write_catalog(
            tmp_path,
            [{"id": object_id, "mesh": "meshes/c.stl", "mass": 1, "friction": 1}],
            {"c.stl": box(0.05, 0.05, 0.05)},
        )
        with pytest.raises(CatalogError, match=refused):
            load_catalog(path)

    def test_a_path_that_is_no_catalog_file_is_named(self, tmp_path):
        with pytest.raises(CatalogError, match="is a directory, not a catalog file"):
            load_catalog(tmp_path)
        (tmp_path / "m.stl").write_bytes(bytes(range(256)))
        with pytest.raises(CatalogError, match=r"m\.stl: not a text file"):
            load_catalog(tmp_path / "m.stl")
        (tmp_path / "twice.yaml").write_text("objects: []\nobjects: []\n")
        with pytest.raises(CatalogError, match="repeated key 'objects'"):
            load_catalog(tmp_path / "twice.yaml")


def test_an_order_naming_one_object_twice_is_refused(printed):
    with pytest.raises(KeyError, match=r"object id\(s\) duck_1 repeated in the order: each catalog id is one object"):
        printed.resolve(["duck_1", "l_1", "duck_1"])
    assert printed.order_problem(["duck_1", "duck_2"]) is None


class TestWhatAUserGetsWrong:
    """Mistakes a user writing their own catalog makes, each named before anything is planned."""

    def cube_with_grasp(self, tmp_path, grasp):
        entry = {"id": "cube", "mesh": "meshes/c.stl", "mass": 0.1, "friction": 0.5, "grasp": grasp}
        return write_catalog(tmp_path, [entry], {"c.stl": box(0.05, 0.05, 0.05)})

    def test_a_part_that_fits_the_container_but_no_planned_pose_is_refused(self, tmp_path):
        # 300 mm fits the 304.8 mm container, but every pose keeps 4 mm (wall_clearance less its
        # tolerance) from both walls: 296.8 mm of room
        path = write_catalog(
            tmp_path,
            [{"id": "rail", "mesh": "meshes/r.stl", "mass": 0.3, "friction": 0.5}],
            {"r.stl": box(0.04, 0.30, 0.03)},
        )
        with pytest.raises(
            CatalogError,
            match=r"object 'rail'.*\(30 x 40 x 300 mm\) is larger than the container less the 4 mm "
            r"planned poses keep from each wall \(objective\.wall_clearance\): 144 x 297 x 105 mm",
        ):
            load_catalog(path)
        # 295 mm fits that room
        assert load_catalog(
            write_catalog(
                tmp_path,
                [{"id": "rail", "mesh": "meshes/r.stl", "mass": 0.3, "friction": 0.5}],
                {"r.stl": box(0.04, 0.295, 0.03)},
            )
        )["rail"].extents[1] == pytest.approx(0.295)

    @pytest.mark.parametrize(
        ("grasp", "message"),
        [
            # xyz written in millimetres: the tcp lies 20 m off
            (
                "{xyz: [0, 0, 20], rpy: [3.14159265, 0, 0], width: 0.05}",
                r"closes on nothing: no part of the object lies between its fingers \(tcp at 0\.0, 0\.0, 20000\.0 mm",
            ),
            # wider than the cube: the pads would close on air, 10 mm off each face
            ("{xyz: [0, 0, 0.02], rpy: [3.14159265, 0, 0], width: 0.07}", r"\+y pad stands 10\.0 mm off the object"),
            # narrower than the cube: the fingertips would be 5 mm inside it
            (
                "{xyz: [0, 0, 0.02], rpy: [3.14159265, 0, 0], width: 0.04}",
                r"fingers would be inside the object: at width 40\.0 mm its surface crosses a finger 5\.0 mm",
            ),
            # rpy written in degrees
            (
                "{xyz: [0, 0, 0.02], rpy: [180, 0, 0], width: 0.05}",
                r"rpy \[180\.0, 0\.0, 0\.0\] is beyond a turn: rpy is in radians",
            ),
        ],
    )
    def test_a_grasp_that_would_not_hold_the_object_is_refused(self, tmp_path, grasp, message):
        with pytest.raises(CatalogError, match=rf"object 'cube' \(entry 1\): .*{message}"):
            load_catalog(self.cube_with_grasp(tmp_path, grasp))

    def test_a_grasp_whose_fingertips_reach_below_the_object_is_refused_saying_how_far_to_raise_it(self, tmp_path):
        # a 20 mm cube held at its middle: the tips, 18 mm beyond the tcp, end 8 mm into the floor.
        # It loaded, and every plan for it was optimizer-infeasible with an empty detail
        entry = {
            "id": "small",
            "mesh": "meshes/s.stl",
            "mass": 0.05,
            "friction": 0.5,
            "grasp": "{xyz: [0, 0, 0.01], rpy: [3.14159265, 0, 0], width: 0.02}",
        }
        path = write_catalog(tmp_path, [entry], {"s.stl": box(0.02, 0.02, 0.02)})
        with pytest.raises(
            CatalogError,
            match=r"object 'small'.*fingertips reach 8\.0 mm past the object's far side along the approach.*"
            r"\(up, for a grasp from the top\) by at least 8\.0 mm",
        ):
            load_catalog(path)
        entry["grasp"] = "{xyz: [0, 0, 0.018], rpy: [3.14159265, 0, 0], width: 0.02}"  # tips level with its bottom
        assert load_catalog(write_catalog(tmp_path, [entry], {})).objects["small"].grasp.width == 0.02

    def test_a_side_grasps_fingertips_are_measured_along_its_approach(self, tmp_path):
        # a grasp from the side (approach +x) near the bottom of a 60 x 40 x 100 mm box: its tips
        # end 22 mm inside the far side. Measured in the object's own z (the fingers reach 3 mm below
        # its bottom), it was refused, though set down on its side they touch nothing
        tall = {
            "id": "tall",
            "mesh": "meshes/t.stl",
            "mass": 0.1,
            "friction": 0.5,
            "grasp": "{xyz: [-0.010, 0, 0.008], rpy: [0, 1.5707963, 0], width: 0.04}",
        }
        assert (
            load_catalog(write_catalog(tmp_path, [tall], {"t.stl": box(0.06, 0.04, 0.1)}))["tall"].grasp.width == 0.04
        )
        # a 20 mm cube held from the side at its middle: its tips end 8 mm past the far side, in every tilt
        cube = {
            "id": "cube",
            "mesh": "meshes/c.stl",
            "mass": 0.05,
            "friction": 0.5,
            "grasp": "{xyz: [0, 0, 0.01], rpy: [0, 1.5707963, 0], width: 0.02}",
        }
        with pytest.raises(CatalogError, match=r"object 'cube'.*fingertips reach 8\.0 mm past the object's far side"):
            load_catalog(write_catalog(tmp_path, [cube], {"c.stl": box(0.02, 0.02, 0.02)}))

    def test_numbers_in_exponent_form_are_numbers(self, tmp_path):
        # YAML 1.1 reads 5e-2 as a string: the strict number fields refused a visible number
        entry = {
            "id": "cube",
            "mesh": "meshes/c.stl",
            "scale": "1e-3",
            "mass": "2e-1",
            "friction": "5E-1",
            "grasp": "{xyz: [0, 0, 2.0e-2], rpy: [3.14159265, 0, 0], width: 5e-2}",
        }
        cube = load_catalog(write_catalog(tmp_path, [entry], {"c.stl": box(50, 50, 50)}))["cube"]
        assert (cube.mass, cube.friction, cube.grasp.width) == (0.2, 0.5, 0.05)
        assert cube.extents == pytest.approx([0.05, 0.05, 0.05])

    def test_a_mesh_in_millimetres_is_refused_with_a_hint_at_the_scale(self, tmp_path):
        path = write_catalog(
            tmp_path,
            [{"id": "mm", "mesh": "meshes/mm.stl", "mass": 0.1, "friction": 0.5}],
            {"mm.stl": box(50, 40, 30)},
        )
        with pytest.raises(
            CatalogError,
            match=r"larger than the container.*\(is the mesh in other units\? `scale: 0\.001` \(millimetres\) makes it "
            r"30 x 40 x 50 mm\)$",
        ):
            load_catalog(path)
        path.write_text(path.read_text() + "    scale: 0.001\n")
        assert load_catalog(path)["mm"].extents == pytest.approx([0.05, 0.04, 0.03])

    def test_a_mesh_in_centimetres_or_inches_is_told_each_size_it_could_be(self, tmp_path):
        # only millimetres were hinted, and only past ten times the container: a centimetre box
        # given 0.001 became a 6 mm object refused for its grasp, an inch box got no hint at all
        entry = {"id": "cm", "mesh": "meshes/b.stl", "mass": 0.1, "friction": 0.5}
        path = write_catalog(tmp_path, [entry], {"b.stl": box(6, 5, 4)})  # 6 x 5 x 4 cm, read as metres
        with pytest.raises(CatalogError, match=r"`scale: 0\.01` \(centimetres\) makes it 40 x 50 x 60 mm") as err:
            load_catalog(path)
        assert "`scale: 0.001` (millimetres) makes it 4 x 5 x 6 mm" in str(err.value)
        path.write_text(path.read_text() + "    scale: 0.001\n")
        with pytest.raises(
            CatalogError, match=r"\(6\.0 x 5\.0 x 4\.0 mm after `scale: 0\.001`: is that the mesh's unit\?\)"
        ):
            load_catalog(path)
        path.write_text(path.read_text().replace("scale: 0.001", "scale: 100"))  # a slip the other way
        with pytest.raises(CatalogError, match=r"`scale: 0\.01` \(centimetres\) makes it 40 x 50 x 60 mm"):
            load_catalog(path)
        (tmp_path / "in").mkdir()
        inches = write_catalog(tmp_path / "in", [entry], {"b.stl": box(2.0, 2.5, 3.0)})  # 51 x 64 x 76 mm
        with pytest.raises(CatalogError, match=r"`scale: 0\.0254` \(inches\) makes it 51 x 64 x 76 mm"):
            load_catalog(inches)

    @pytest.mark.parametrize(
        ("written", "shown"), [("4006381333931", "4006381333931"), ("0123", "83"), ("off", "False")]
    )
    def test_an_id_yaml_reads_as_a_number_or_a_boolean_is_refused_with_the_quoting_that_keeps_it(
        self, tmp_path, written, shown
    ):
        path = write_catalog(
            tmp_path,
            [{"id": "x", "mesh": "meshes/c.stl", "scale": 0.001, "mass": 0.1, "friction": 0.5}],
            {"c.stl": box(50, 50, 50)},
        )
        path.write_text(path.read_text().replace("id: x", f"id: {written}"))
        with pytest.raises(
            CatalogError, match=rf"'id': .*reads as a (number|boolean) in YAML \({shown}\), not as text: quote"
        ):
            load_catalog(path)
        path.write_text(path.read_text().replace(f"id: {written}", f"id: '{written}'"))
        assert list(load_catalog(path).objects) == [written]

    def test_faces_wound_inward_are_turned_out_with_a_warning_and_the_true_volume(self, tmp_path):
        # a fifth of a closed sphere's faces reversed: it read 67 of its 112 cm^3, silently, and
        # the simulator took it for concave and decomposed it (a 60 mm ball fell 122 m)
        ball = trimesh.creation.icosphere(subdivisions=3, radius=0.03)
        faces = ball.faces.copy()
        flip = np.random.default_rng(0).choice(len(faces), len(faces) // 5, replace=False)
        faces[flip] = faces[flip][:, ::-1]
        ball = trimesh.Trimesh(ball.vertices + [0, 0, 0.03], faces, process=False)
        assert not ball.is_winding_consistent
        path = write_catalog(
            tmp_path, [{"id": "ball", "mesh": "meshes/b.stl", "mass": 0.1, "friction": 0.5}], {"b.stl": ball}
        )
        with pytest.warns(CatalogWarning, match=r"object 'ball'.*wound inconsistently.*turned to face outward, volume"):
            ball_loaded = load_catalog(path)["ball"]
        true_volume = trimesh.creation.icosphere(subdivisions=3, radius=0.03).volume
        assert ball_loaded.volume == pytest.approx(true_volume, rel=1e-6)
        assert ball_loaded.mesh.is_winding_consistent and ball_loaded.mesh.volume > 0
        assert ball_loaded.mesh.center_mass == pytest.approx([0, 0, 0.03], abs=1e-4)

    def test_an_object_its_grasp_cannot_carry_loads_with_a_warning_that_gives_the_forces(self, tmp_path):
        # 2.5 kg weighs 24.5 N; two pads at 40 N with friction 1.5 x 0.15 hold 18 N: it slipped
        # out in the simulator as a grasp failure, and kinematic mode called it placed
        entry = {"id": "slick", "mesh": "meshes/c.stl", "mass": 2.5, "friction": 0.15}
        path = write_catalog(tmp_path, [entry], {"c.stl": box(0.05, 0.05, 0.05)})
        with pytest.warns(
            CatalogWarning, match=r"object 'slick'.*weighs 24\.5 N, more than the 18\.0 N its grasp holds"
        ):
            load_catalog(path)
        entry["friction"] = 0.5  # 60 N: it holds
        path = write_catalog(tmp_path, [entry], {})
        with warnings.catch_warnings():
            warnings.simplefilter("error", CatalogWarning)
            load_catalog(path)

    def test_a_grasp_on_the_faces_within_a_cloud_spacing_loads(self, tmp_path):
        for width in (0.048, 0.05, 0.052):
            grasp = f"{{xyz: [0, 0, 0.02], rpy: [3.14159265, 0, 0], width: {width}}}"
            assert load_catalog(self.cube_with_grasp(tmp_path, grasp))["cube"].grasp.width == width

    def test_a_mesh_of_several_bodies_loads_with_a_warning(self, tmp_path):
        pair = trimesh.util.concatenate([box(0.03, 0.03, 0.03), box(0.03, 0.03, 0.03).apply_translation((0.05, 0, 0))])
        path = write_catalog(
            tmp_path, [{"id": "pair", "mesh": "meshes/p.stl", "mass": 0.1, "friction": 0.5}], {"p.stl": pair}
        )
        with pytest.warns(
            CatalogWarning, match=r"object 'pair'.*mesh has 2 separate bodies; they are planned and grasped as one"
        ):
            assert load_catalog(path)["pair"].volume == pytest.approx(2 * 0.03**3, rel=0.01)

    def test_a_directory_given_as_the_mesh_is_named(self, tmp_path):
        (tmp_path / "meshes" / "parts").mkdir(parents=True)
        path = write_catalog(tmp_path, [{"id": "d", "mesh": "meshes/parts", "mass": 0.1, "friction": 0.5}], {})
        with pytest.raises(CatalogError, match=r"object 'd' \(entry 1\): mesh .*parts is a directory, not a mesh file"):
            load_catalog(path)

    def test_a_step_file_says_which_formats_load_without_an_extra(self, tmp_path):
        (tmp_path / "meshes").mkdir()
        (tmp_path / "meshes" / "part.step").write_text(
            "ISO-10303-21;\nHEADER;\nENDSEC;\nDATA;\nENDSEC;\nEND-ISO-10303-21;\n"
        )
        path = write_catalog(tmp_path, [{"id": "part", "mesh": "meshes/part.step", "mass": 0.1, "friction": 0.5}], {})
        with pytest.raises(
            CatalogError,
            match=r"object 'part'.*trimesh reads \.step files only with an optional package \(No module named "
            r"'cascadio'\); export the mesh as STL, OBJ, PLY or GLB",
        ):
            load_catalog(path)
