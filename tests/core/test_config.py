import re

import pytest
import torch

from core.config import DEFAULT_CONFIG_PATH, ConfigError, DensepackConfig, config_from_dict, load_config


def test_default_config_has_the_paper_values():
    c = load_config()
    assert c.container.inner == pytest.approx((0.1524, 0.3048, 0.1016))
    assert c.heightmap.cell == 0.005
    w = c.objective.weights
    assert (w.volume, w.centroid, w.packing_gap, w.height_max, w.height_centroid) == (2, 2, 2, 10, 5)
    assert (w.frontier, w.collision, w.bounds, w.orientation_cone, w.orientation_tilt) == (10, 50, 50, 50, 4)
    assert c.objective.frontier_gate == 0.7
    assert c.objective.cone_half_angle == pytest.approx(0.785398, abs=1e-5)
    assert (c.cma.population, c.cma.max_generations, c.cma.sigma0, c.cma.patience, c.cma.restarts) == (
        128,
        200,
        1.0,
        50,
        3,
    )
    assert (c.hm.low.cell, c.hm.low.yaws, c.hm.high.cell, c.hm.high.yaws) == (0.010, 8, 0.005, 16)


def test_bad_value_names_the_key():
    with pytest.raises(ConfigError, match=r"objective\.weights\.collision"):
        config_from_dict({"objective": {"weights": {"collision": -1}}})


def test_a_real_station_whose_speeds_the_panda_refuses_is_refused_by_both_keys():
    # the driver refused each move above hardware.panda.max_speed as an "unreachable pose": every
    # pick failed, order after order, instead of the config once
    slow_arm = {"hardware": {"panda": {"max_speed": 0.2}}}
    with pytest.raises(
        ConfigError, match=r"execution\.transport_speed 0\.3 m/s is above hardware\.panda\.max_speed 0\.2"
    ):
        config_from_dict({**slow_arm, "server": {"station": "real"}})
    assert config_from_dict(slow_arm).server.station == "sim"  # the simulator has no such limit
    # the shipped real config passes
    assert load_config(DEFAULT_CONFIG_PATH.parent / "panda.yaml").server.station == "real"


@pytest.mark.parametrize(
    ("section", "message"),
    [
        # 346 GiB heightmap
        (
            {"container": {"inner": [152.4, 304.8, 101.6]}},
            r"container\.inner.*152\.4 m is longer than the arm can reach",
        ),
        ({"container": {"height_limit": 105}}, r"container\.height_limit.*lengths are in metres"),
        # planned nothing
        ({"heightmap": {"cell": 5}}, r"heightmap\.cell 5 m is coarser than a quarter of the container's smallest side"),
        ({"geometry": {"cloud_spacing": 4}}, r"geometry\.cloud_spacing 4 m"),  # blamed the catalog
        ({"hm": {"low": {"cell": 10, "yaws": 8}}}, r"hm\.low\.cell 10 m"),
    ],
)
def test_a_length_in_millimetres_is_refused_by_its_key(section, message):
    with pytest.raises(ConfigError, match=message):
        config_from_dict(section)


def test_a_real_cell_outside_the_arms_workspace_box_is_refused_naming_the_keys():
    # the driver refused every target there: each placement failed as an "unreachable pose"
    real = {"server": {"station": "real"}}
    with pytest.raises(
        ConfigError,
        match=r"layout\.ws_origin \(the container\): x 1\.400\.\.1\.552, y -0\.152\.\.0\.152 m is not inside "
        r"hardware\.panda\.workspace_lo/hi \(x 0\.150\.\.0\.850, y -0\.500\.\.0\.600 m\)",
    ):
        config_from_dict({**real, "layout": {"ws_origin": [1.40, -0.1524, 0.005]}})
    with pytest.raises(
        ConfigError, match=r"layout\.staging_center and staging_half_size: x 0\.420\.\.0\.480, y 0\.620"
    ):
        config_from_dict({**real, "layout": {"staging_center": [0.45, 0.65]}})
    assert config_from_dict({"layout": {"ws_origin": [1.40, -0.1524, 0.005]}}).server.station == "sim"


@pytest.mark.parametrize(
    ("hardware", "message"),
    [
        # every target refused as outside the box
        (
            {"panda": {"workspace_lo": [0.85, 0.6, 0.75], "workspace_hi": [0.15, -0.5, 0.0]}},
            r"'hardware\.panda': Value error, workspace_lo \[0\.85, 0\.6, 0\.75\] is not below workspace_hi "
            r"\[0\.15, -0\.5, 0\.0\] in x: the workspace box is empty$",
        ),
        # the reflex faulted the station at every contact the descent's guard stops (the
        # simulator has none: a sim config may raise a guard past it)
        (
            {"panda": {"collision_force": 5.0}},
            r"hardware\.panda\.collision_force 5 N is not above execution\.descent_force_threshold 3 N x "
            r"hardware\.panda\.reaction_margin 2",
        ),
        ({"panda": {"gripper_speed": 0.5}}, r"'hardware\.panda\.gripper_speed': .*less than or equal to 0\.1"),
        ({"panda": {"max_speed": 5.0}}, r"'hardware\.panda\.max_speed': .*less than or equal to 1\.7"),
        # the second shadowed the first in calibration and in faults
        (
            {"cameras": [{"name": "d415", "serial": "1"}, {"name": "d415", "serial": "2"}]},
            r"'hardware': Value error, cameras: two cameras have the name 'd415'$",
        ),
        (
            {"cameras": [{"name": "d415", "serial": "1"}, {"name": "d455", "serial": "1"}]},
            r"two cameras have the serial '1'$",
        ),
    ],
)
def test_hardware_settings_that_cannot_work_are_refused_naming_the_keys(hardware, message):
    with pytest.raises(ConfigError, match=message):
        config_from_dict({"hardware": hardware, "server": {"station": "real"}})


def test_a_marker_opencv_does_not_know_is_refused_by_its_key():
    # each was a traceback (KeyError, cv2.error) at the first calibration
    with pytest.raises(ConfigError, match=r"perception\.marker\.dictionary': .*unknown ArUco dictionary 'DICT_4x4_50'"):
        config_from_dict({"perception": {"marker": {"dictionary": "DICT_4x4_50"}}})
    with pytest.raises(ConfigError, match=r"perception\.marker': .*id 60 is not in DICT_4X4_50, which holds ids 0-49"):
        config_from_dict({"perception": {"marker": {"id": 60}}})
    marker = config_from_dict({"perception": {"marker": {"dictionary": "DICT_APRILTAG_36h11", "id": 300}}})
    assert marker.perception.marker.id == 300


def test_unknown_key_is_refused():
    with pytest.raises(ConfigError, match=r"cma\.populaton"):
        config_from_dict({"cma": {"populaton": 64}})


def test_an_unknown_key_is_answered_with_the_nearest_key_or_the_section_s_keys_and_a_catalog_is_named():
    # "Extra inputs are not permitted (got 8)" named neither the key meant nor what the section takes
    with pytest.raises(ConfigError, match=r"config key 'cma\.popsize': unknown key; did you mean 'population'\?$"):
        config_from_dict({"cma": {"popsize": 8}})
    with pytest.raises(
        ConfigError, match=r"'sim\.cameras\.0\.flyingpixels': unknown key; did you mean 'flying_pixel_rate'"
    ):
        config_from_dict({"sim": {"cameras": [{"name": "a", "flyingpixels": 0.5}]}})
    with pytest.raises(ConfigError, match=r"'heightmap\.zzz': unknown key; this section takes cell, "):
        config_from_dict({"heightmap": {"zzz": 1}})
    catalog = {"objects": [{"id": f"part_{n}", "mesh": "m.stl", "mass": 0.1, "friction": 0.5} for n in range(20)]}
    with pytest.raises(ConfigError) as err:
        config_from_dict(catalog)
    assert (
        str(err.value)
        == "<dict>: config key 'objects': a config has no 'objects:': this file is a catalog (give it with --catalog)"
    )
    with pytest.raises(ConfigError) as err:
        config_from_dict({"cma": {"population": ["x"] * 100}})  # a long bad value is quoted, not dumped
    assert "(got ['x', 'x'," in str(err.value) and len(str(err.value)) < 200


@pytest.mark.parametrize(
    ("section", "wrong", "said"),
    [
        ({"cma": {"restarts": True}}, "cma.restarts", "should be a number, unquoted"),
        ({"objective": {"weights": {"volume": True}}}, "objective.weights.volume", "should be a number"),
        ({"container": {"height_limit": "0.1"}}, "container.height_limit", "should be a number, unquoted"),
        ({"layout": {"staging_center": [0.45, "0.38"]}}, "layout.staging_center", "should be a number"),
        ({"objective": {"stability_required": "no"}}, "objective.stability_required", "should be true or false"),
        ({"push": {"enabled": 1}}, "push.enabled", "should be true or false"),
        # inside Annotated, which pydantic strips from a field's own type only (helper-54)
        ({"cma": {"scan_grid": [True, 24, 8]}}, "cma.scan_grid", "should be a number"),
        ({"container": {"inner": ["0.1524", 0.3048, 0.1016]}}, "container.inner", "should be a number"),
        ({"server": {"viewer_port": True}}, "server.viewer_port", "should be a number"),
    ],
)
def test_a_boolean_or_a_quoted_value_for_a_number_or_a_flag_is_refused_as_the_catalog_refuses_it(section, wrong, said):
    # lax mode loaded each silently: `restarts: true` as 1, "0.1" as 0.1, "no" as false
    with pytest.raises(ConfigError, match=rf"config key '{re.escape(wrong)}': Value error, {said}"):
        config_from_dict(section)
    assert config_from_dict({"cma": {"restarts": 2}, "container": {"height_limit": 0.1}}).cma.restarts == 2


def test_missing_file_and_bad_yaml(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("cma: [1, 2\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(bad)


def test_inf_nan_a_repeated_key_and_a_non_mapping_are_refused_by_name(tmp_path):
    with pytest.raises(ConfigError, match=r"'heightmap\.cell': Input should be a finite number \(got inf\)"):
        config_from_dict({"heightmap": {"cell": float("inf")}})
    with pytest.raises(ConfigError, match=r"'container\.inner\.0': Input should be a finite number \(got nan\)"):
        config_from_dict({"container": {"inner": [float("nan"), 0.3, 0.1]}})
    twice = tmp_path / "twice.yaml"
    twice.write_text("cma: {seed: 1}\nheightmap: {cell: 0.005}\ncma: {population: 64}\n")
    with pytest.raises(ConfigError, match=r"twice\.yaml: not valid YAML: repeated key 'cma'"):
        load_config(twice)
    # YAML 1.1 reads on/off/yes/no as booleans: the key was reported as 'heightmap.1'
    boolean = tmp_path / "on.yaml"
    boolean.write_text("heightmap:\n  on: 3\n")
    with pytest.raises(ConfigError, match=r"on\.yaml: not valid YAML: key 'on' reads as true: quote it"):
        load_config(boolean)
    listed = tmp_path / "list.yaml"
    listed.write_text("[]\n")
    with pytest.raises(ConfigError, match="top level must be a mapping, got list"):
        load_config(listed)
    with pytest.raises(ConfigError, match="is a directory, not a config file"):
        load_config(tmp_path)


def test_another_config_is_laid_over_default_yaml_and_an_error_names_the_file_it_came_from(tmp_path, monkeypatch):
    # config/panda.yaml says "everything not set here comes from config/default.yaml", but only
    # the given file was read: an edit of default.yaml never reached panda.yaml or a user's file
    import core.config

    defaults = tmp_path / "default.yaml"
    defaults.write_text(DEFAULT_CONFIG_PATH.read_text().replace("population: 128", "population: 96"))
    monkeypatch.setattr(core.config, "DEFAULT_CONFIG_PATH", defaults)
    mine = tmp_path / "mine.yaml"
    mine.write_text("cma:\n  max_generations: 50\nheightmap:\n  cell: 0.004\n")
    config = load_config(mine)
    assert (config.cma.population, config.cma.max_generations, config.heightmap.cell) == (96, 50, 0.004)
    assert config.cma.restarts == DensepackConfig().cma.restarts  # the rest of the block stays
    assert load_config(defaults).cma.max_generations == DensepackConfig().cma.max_generations
    mine.write_text("cma:\n  population: -3\n")
    with pytest.raises(ConfigError, match=r"mine\.yaml: config key 'cma\.population'"):
        load_config(mine)
    defaults.write_text("cma:\n  patience: -1\n")
    with pytest.raises(ConfigError, match=r"default\.yaml \(under .*mine\.yaml\): config key 'cma\.patience'"):
        load_config(mine)


def test_default_yaml_documents_exactly_the_schema_defaults():
    assert load_config() == DensepackConfig()
    import yaml

    def keys(tree: dict, prefix: str = "") -> set[str]:
        out = set()
        for k, v in tree.items():
            out.add(prefix + k)
            if isinstance(v, dict):
                out |= keys(v, f"{prefix}{k}.")
        return out

    # every setting is there to read and edit (perception.threads was not)
    assert keys(DensepackConfig().model_dump()) - keys(yaml.safe_load(DEFAULT_CONFIG_PATH.read_text())) == set()


def test_cuda_is_refused_by_its_key_where_torch_cannot_reach_a_gpu():
    if torch.cuda.is_available():
        assert config_from_dict({"cma": {"device": "cuda"}}).cma.device == "cuda"
        return
    why = "built without CUDA" if not torch.backends.cuda.is_built() else "sees no CUDA device"
    refused = rf"config key 'cma\.device': Value error, 'cuda' requested, but .*{why}.*set cpu"
    with pytest.raises(ConfigError, match=refused):
        config_from_dict({"cma": {"device": "cuda"}})


def test_a_sensor_rate_that_is_not_a_whole_number_of_physics_steps_is_refused(tmp_path):
    # 100 Hz at 240 Hz steps streamed at 120 Hz while the sensor said 100
    bad = tmp_path / "rate.yaml"
    bad.write_text("sim:\n  ft_rate: 100.0\n")
    with pytest.raises(
        ConfigError, match=r"sim.ft_rate 100 Hz is not a whole number of physics steps .* use 80 or 120 Hz"
    ):
        load_config(bad)
    assert load_config(None).sim.ft_rate * load_config(None).sim.time_step == pytest.approx(0.5)


@pytest.mark.parametrize(
    ("ft", "refused"),
    [
        ({"mount_rpy": [0.0, 0.0, 45.0]}, r"hardware\.ft.*mount_rpy \[0\.0, 0\.0, 45\.0\] is in radians, not degrees"),
        ({"rate": 100.0, "max_age": 0.015}, r"hardware\.ft.*max_age 0\.015 s is shorter than two samples at rate 100"),
        ({"stack_height": 35.0}, r"hardware\.ft.*stack_height 35\.0 m is longer than any F/T stack: it is in metres"),
    ],
)
def test_wrist_sensor_values_in_the_wrong_units_are_refused_by_key(ft, refused):
    # each was accepted: 45 "degrees" turned the sensor frame by 58 deg, and every read was stale
    with pytest.raises(ConfigError, match=refused):
        config_from_dict({"hardware": {"ft": ft}})
    assert config_from_dict({"hardware": {"ft": {"mount_rpy": [0.0, 0.0, 0.785], "stack_height": 0.035}}})


def test_relative_file_paths_in_a_config_are_taken_from_its_folder(tmp_path, monkeypatch):
    # `cd /tmp && densepack serve --config /tmp/review/my.yaml` looked for ./catalog.yaml
    folder = tmp_path / "site"
    folder.mkdir()
    (folder / "my.yaml").write_text(
        "server:\n  catalog: parts/catalog.yaml\nsim:\n  cache_dir: ../cache\n"
        "hardware:\n  cameras:\n    - {name: left, playback: left.bag}\n"
        "    - {name: right, playback: /data/right.bag}\n"
    )
    monkeypatch.chdir(tmp_path)
    config = load_config(folder / "my.yaml")
    assert config.server.catalog == str(folder / "parts" / "catalog.yaml")
    assert config.sim.cache_dir == str(tmp_path / "cache")
    assert [c.playback for c in config.hardware.cameras] == [str(folder / "left.bag"), "/data/right.bag"]
    assert load_config().server.catalog is None  # the defaults name no file


@pytest.mark.parametrize(
    ("written", "read"),
    [
        ("sqlite:///orders.db", "sqlite:///{folder}/orders.db"),
        ("sqlite+pysqlite:///../orders.db", "sqlite+pysqlite:///{tmp}/orders.db"),
        ("sqlite:////srv/orders.db", "sqlite:////srv/orders.db"),
        ("sqlite:///:memory:", "sqlite:///:memory:"),
        ("postgresql://db.example/orders", "postgresql://db.example/orders"),
    ],
)
def test_a_relative_sqlite_database_in_a_config_is_taken_from_its_folder(tmp_path, monkeypatch, written, read):
    # `serve` from two folders used two databases
    folder = tmp_path / "site"
    folder.mkdir()
    (folder / "my.yaml").write_text(f"server:\n  db_url: '{written}'\n")
    monkeypatch.chdir(tmp_path)
    assert load_config(folder / "my.yaml").server.db_url == read.format(folder=folder, tmp=tmp_path)
