"""The car studio: its state behind the page, and the page itself in a real headless Chromium."""

import json
import subprocess
import sys
import time
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import A2C
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from sb3_selfreflect.envs.car.car_maps import builtin_map, load_map, save_png
from sb3_selfreflect.envs.car.sonar_car import SonarCarEnv
from sb3_selfreflect.experiments.zoo import ZOO_CONFIGS
from sb3_selfreflect.studio.car_models import CarModel, find_vec_normalize, load_car_model
from sb3_selfreflect.studio.car_studio import CarStudio, StudioError, offered_models
from sb3_selfreflect.studio.server import CarStudioServer
from tests.local_servers import headless_chromium

ROOT = Path(__file__).resolve().parents[1]
SCALE = 1.5  # the page's screen pixels per map pixel (studio.js)
PIXELS_PER_METRE = 50


def until(condition: Callable[[], Any], timeout: float = 20.0, what: str = "the condition") -> Any:
    """Poll ``condition`` until it returns something true; fail naming ``what`` after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.05)
    pytest.fail(f"{what} did not happen within {timeout} s")


def drive_east(map_file: Path, steps: int = 80) -> float:
    """How far east the car gets holding its heading from the start, walls blocking."""
    env = SonarCarEnv(map=str(map_file), wall_mode="block")
    env.reset()
    x = 0.0
    for _ in range(steps):
        _, _, terminated, _, info = env.step(0)
        x = info["position"][0]
        if terminated:
            break
    env.close()
    return x


@pytest.fixture(scope="module")
def zoo_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A car trained briefly through the real CLI: rl-zoo3's layout, 4 stacked frames, VecNormalize."""
    folder = tmp_path_factory.mktemp("zoo")
    command = [sys.executable, "-m", "sb3_selfreflect", "train", "--algo", "a2c", "--env", "SonarCar-v0"]
    command += ["--conf-file", str(ZOO_CONFIGS / "a2c.yml"), "-n", "800", "-f", str(folder)]
    command += ["--eval-freq", "-1", "--seed", "0"]
    subprocess.run(command, check=True, capture_output=True, cwd=ROOT, timeout=300)
    return folder / "a2c" / "SonarCar-v0_1" / "SonarCar-v0.zip"


@pytest.fixture
def cartpole_model(tmp_path: Path) -> Path:
    path = tmp_path / "cartpole.zip"
    A2C("MlpPolicy", gym.make("CartPole-v1"), device="cpu").save(path)
    return path


# --- the state behind the page ------------------------------------------------------------------


def test_a_saved_map_is_the_png_the_car_reads(tmp_path: Path) -> None:
    studio = CarStudio("obstacles", maps=tmp_path)
    try:
        message = studio.save_map("saved.png")
    finally:
        studio.stop()
    assert "saved" in message
    saved, original = load_map(tmp_path / "saved.png"), builtin_map("obstacles")
    assert np.allclose(saved.target, original.target, atol=0.02) and np.allclose(
        saved.start[:2], original.start[:2], atol=0.02
    )
    # The same walls and sand, cell for cell but a one-cell rim.
    for walls in (True, False):
        assert np.mean(saved.raster(walls) != original.raster(walls)) < 0.02


@pytest.mark.parametrize(("name", "problem"), [("saved.yaml", r"ending in \.png"), ("missing/saved.png", "no folders")])
def test_saving_refuses_what_the_car_cannot_read(tmp_path: Path, name: str, problem: str) -> None:
    studio = CarStudio("open", maps=tmp_path)
    try:
        with pytest.raises(StudioError, match=problem):
            studio.save_map(name)
    finally:
        studio.stop()


def test_a_map_that_cannot_be_driven_is_refused_and_the_last_one_kept(tmp_path: Path) -> None:
    studio = CarStudio("open", maps=tmp_path)
    try:
        closed = builtin_map("open")
        closed = type(closed)(closed.size, ((6.0, 0.0, 6.0, 6.0, 0.15),), (), closed.start, closed.target)
        with pytest.raises(StudioError, match="cannot be reached"):
            studio.submit_map(save_png(closed, tmp_path / "closed.png").read_bytes())
        with pytest.raises(StudioError, match="not a PNG"):
            studio.submit_map(b"GIF89a")
        with pytest.raises(StudioError, match="no such file in the maps folder"):
            studio.load_map("nowhere.yaml")
        assert studio.car_map.walls == () and not load_map(studio.map_file).walls
    finally:
        studio.stop()


@pytest.mark.slow
def test_a_model_is_found_as_enjoy_finds_it(zoo_model: Path, tmp_path: Path) -> None:
    found = load_car_model(zoo_model)
    assert (found.algo, found.env_id) == ("a2c", "SonarCar-v0")
    assert found.hyperparams["frame_stack"] == 4 and found.env_kwargs["wall_mode"] == "block"
    sonars = len(found.env_kwargs.get("sonar_angles", (0.0, 45.0, -45.0)))
    venv = found.make_env(_open_map(tmp_path))
    try:
        # The saved world on the drawn map: 4 stacked frames of the entry's sonars and the angle.
        assert venv.observation_space.shape == (4 * (sonars + 1),) and find_vec_normalize(venv) is not None
        assert not find_vec_normalize(venv).training  # type: ignore[union-attr]
    finally:
        venv.close()


def _open_map(folder: Path) -> Path:
    return save_png(builtin_map("open"), folder / "open.png")


def test_models_the_studio_cannot_drive_are_named(tmp_path: Path, cartpole_model: Path) -> None:
    with pytest.raises(ValueError, match="no such file"):
        load_car_model(tmp_path / "none.zip")
    with pytest.raises(ValueError, match="cannot tell which algorithm"):
        load_car_model(cartpole_model)
    with pytest.raises(ValueError, match="unknown algorithm 'a3c'"):
        load_car_model(cartpole_model, "a3c")
    not_a_model = tmp_path / "broken.zip"
    not_a_model.write_bytes(b"PK not a zip")
    with pytest.raises(ValueError, match="cannot be loaded as a2c"):
        load_car_model(not_a_model, "a2c")
    studio = CarStudio("open", models=offered_models([cartpole_model]))
    try:
        with pytest.raises(StudioError, match=r"Discrete\(2\).*another world"):
            studio.load_model(str(cartpole_model), "a2c")
        with pytest.raises(StudioError, match=r"no model 'other\.zip' is offered"):
            studio.load_model("other.zip", "a2c")
        assert studio.model is None
    finally:
        studio.stop()


def _bare_car(folder: Path, **env_kwargs: Any) -> CarModel:
    """An untrained A2C car with saved normalisation statistics, as :func:`load_car_model` returns one."""
    venv = VecNormalize(DummyVecEnv([lambda: SonarCarEnv(**env_kwargs)]))
    venv.reset()
    for _ in range(50):
        venv.step(np.array([venv.action_space.sample()]))
    venv.save(str(folder / "vecnormalize.pkl"))
    model = A2C("MlpPolicy", venv, seed=0, device="cpu")
    venv.close()
    return CarModel(
        model,
        "a2c",
        "SonarCar-v0",
        folder / "car.zip",
        dict(normalize=True, normalize_kwargs={}),
        str(folder),
        dict(env_kwargs),
    )


def test_maps_are_checked_for_the_models_car(tmp_path: Path) -> None:
    # A 0.5 m gap in a wall across the arena: wide enough for the default car, not for a 0.4 m one.
    open_map = builtin_map("open")
    gap = type(open_map)(
        open_map.size,
        ((4.0, 0.0, 4.0, 2.75, 0.1), (4.0, 3.25, 4.0, 6.0, 0.1)),
        (),
        open_map.start,
        open_map.target,
    )
    png = save_png(gap, tmp_path / "gap.png").read_bytes()
    for studio in (CarStudio("open"), CarStudio("open", model=_bare_car(tmp_path, car_radius=0.4))):
        try:
            if studio.model is None:
                assert "accepted" in studio.submit_map(png)
            else:
                with pytest.raises(StudioError, match=r"cannot be reached.*0\.80 m wide"):
                    studio.submit_map(png)
        finally:
            studio.stop()


def test_the_car_drives_greedily_restarts_on_an_edit_and_keeps_its_normalisation(tmp_path: Path) -> None:
    car = _bare_car(tmp_path)
    frames: list[np.ndarray] = []
    studio = CarStudio("obstacles", model=car, publish=frames.append, step_seconds=0.001)
    # What the studio shows is what the model's greedy actions do in its world.
    venv = car.make_env(studio.map_file)
    observation, expected = venv.reset(), [venv.env_method("top_down")[0]]
    for _ in range(15):
        observation, *_ = venv.step(car.model.predict(observation, deterministic=True)[0])
        expected.append(venv.env_method("top_down")[0])
    venv.close()
    try:
        shown = len(frames) - 1  # the first map's still picture, then the episode
        studio.start()
        until(lambda: len(frames) >= shown + len(expected), what="the car's steps")
    finally:
        studio.stop()
    assert all(np.array_equal(a, b) for a, b in zip(frames[shown:], expected))
    # Statistics the studio's training learnt stay with the car when the map changes.
    studio = CarStudio("open", model=car)
    try:
        learnt = find_vec_normalize(studio._venv)  # type: ignore[arg-type]
        learnt.obs_rms.mean = np.full_like(learnt.obs_rms.mean, 0.123)  # type: ignore[union-attr]
        episode = studio.state()["episode"]
        studio.load_map("obstacles")
        assert studio.state()["episode"] == episode + 1 and studio.state()["step"] == 0  # an edit restarts
        kept = find_vec_normalize(studio._venv)  # type: ignore[arg-type]
        assert kept is not learnt and np.allclose(kept.obs_rms.mean, 0.123)  # type: ignore[union-attr]
    finally:
        studio.stop()


@pytest.mark.slow
def test_training_in_the_studio_learns_on_the_drawn_map_and_saves_in_rl_zoos_layout(
    tmp_path: Path, zoo_model: Path
) -> None:
    studio = CarStudio("u_trap", save_model=tmp_path / "logs", models=offered_models([zoo_model])).start()
    try:
        studio.load_model(str(zoo_model))
        before = [p.detach().clone() for p in studio.model.model.policy.parameters()]  # type: ignore[union-attr]
        steps_before = studio.model.model.num_timesteps  # type: ignore[union-attr]
        studio.train(400)
        until(lambda: studio.state()["training"]["finished"], 120, "the training's end")
        state = studio.state()
        trained = studio.model.model.num_timesteps - steps_before  # type: ignore[union-attr]
        assert 400 <= trained < 400 + 64  # whole rollouts of 8 steps in 8 worlds
        assert state["training"] == dict(done=400, total=400, finished=True)
        assert f"trained {trained} steps" in state["notice"]
        after = list(studio.model.model.policy.parameters())  # type: ignore[union-attr]
        assert any(not np.allclose(a.detach(), b) for a, b in zip(after, before))
        saved = load_car_model(tmp_path / "logs" / "a2c" / "SonarCar-v0_1" / "SonarCar-v0.zip")
        assert saved.model.num_timesteps == steps_before + trained and saved.hyperparams["frame_stack"] == 4
        with pytest.raises(StudioError, match="between 1 and"):
            studio.train(0)
    finally:
        studio.stop()


# --- the page, in a real browser ------------------------------------------------------------------


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    with headless_chromium() as session:
        yield session


@pytest.fixture
def page(browser: Any) -> Iterator[Callable[..., CarStudioServer]]:
    """Serve a studio and open its page; the server stops at the end of the test."""
    servers: list[CarStudioServer] = []

    def open_page(map_source: str = "open", **kwargs: Any) -> CarStudioServer:
        server = CarStudioServer(CarStudio(map_source, step_seconds=0.02, **kwargs), port=0).start()
        servers.append(server)
        browser.get(server.url)
        until(
            lambda: browser.execute_script(
                "return document.getElementById('map').width > 0 && "
                "document.getElementById('message').className === 'info' && "
                "document.getElementById('message').textContent.startsWith('Draw')"
            ),
            what="the page's first map",
        )
        return server

    yield open_page
    for server in servers:
        server.stop()


def choose(browser: Any, select: str, value: str) -> None:
    """Choose ``value`` in the page's ``select`` once the page has listed it."""
    from selenium.webdriver.support.select import Select

    element = browser.find_element("id", select)
    until(lambda: value in [o.get_attribute("value") for o in Select(element).options], what=f"{value!r} offered")
    Select(element).select_by_value(value)


def get_json(server: CarStudioServer, path: str) -> Any:
    """A GET of the studio's API, with its token, as the page sends it."""
    request = urllib.request.Request(
        f"http://127.0.0.1:{server.port}{path}", headers={"X-Studio-Token": server.access.token}
    )
    return json.loads(urllib.request.urlopen(request, timeout=5).read())


def message(browser: Any, contains: str) -> str:
    """Wait for the page's message to contain ``contains``; return it."""

    def read() -> str | None:
        text = browser.find_element("id", "message").text
        return text if contains in text else None

    return until(read, what=f"the message {contains!r} (last: {browser.find_element('id', 'message').text!r})")


def stroke(browser: Any, tool: str, points: list[tuple[float, float]], brush: int = 4) -> None:
    """Draw with ``tool`` through ``points`` given in metres of the map (y up)."""
    from selenium.webdriver.common.action_chains import ActionChains

    browser.find_element("id", f"tool-{tool}").click()
    browser.execute_script(f"document.getElementById('brush').value = {brush}")
    canvas = browser.find_element("id", "map")
    height = browser.execute_script("return document.getElementById('map').height")
    width = browser.execute_script("return document.getElementById('map').width")

    def offset(x: float, y: float) -> tuple[int, int]:  # Selenium's offsets start at the element's centre
        column, row = x * PIXELS_PER_METRE, height - y * PIXELS_PER_METRE
        return round((column + 0.5) * SCALE - width * SCALE / 2), round((row + 0.5) * SCALE - height * SCALE / 2)

    actions = ActionChains(browser).move_to_element_with_offset(canvas, *offset(*points[0])).click_and_hold()
    previous = offset(*points[0])
    for point in points[1:]:
        here = offset(*point)
        actions = actions.move_by_offset(here[0] - previous[0], here[1] - previous[1])
        previous = here
    actions.release().perform()


def pixel(browser: Any, x: float, y: float) -> list[int]:
    """The map canvas's colour at (x, y) metres."""
    return browser.execute_script(
        "const c = document.getElementById('map');"
        f"return Array.from(c.getContext('2d').getImageData({int(x * PIXELS_PER_METRE)}, "
        f"c.height - 1 - {int(y * PIXELS_PER_METRE)}, 1, 1).data.slice(0, 3));"
    )


@pytest.mark.slow
def test_a_wall_drawn_across_the_straight_line_is_in_the_saved_map(page: Any, browser: Any, tmp_path: Path) -> None:
    page("open", maps=tmp_path)
    stroke(browser, "wall", [(4.0, 5.0), (4.0, 3.0), (4.0, 1.0)])
    message(browser, "map accepted")
    field = browser.find_element("id", "save-name")
    field.clear()
    field.send_keys("drawn.png")
    browser.find_element("id", "save").click()
    message(browser, "saved")
    drawn = SonarCarEnv(map=str(tmp_path / "drawn.png")).car_map
    walls = drawn.raster(walls=True)
    assert walls[int(3.0 / 0.05), int(4.0 / 0.05)] and walls[int(1.2 / 0.05), int(4.0 / 0.05)]
    assert not walls[int(5.5 / 0.05), int(4.0 / 0.05)] and not walls[int(0.5 / 0.05), int(4.0 / 0.05)]
    # The car holding its heading east reaches the target on the open map and stops at the drawn wall.
    assert drive_east(_open_map(tmp_path)) > 6.5
    assert drive_east(tmp_path / "drawn.png") < 4.0 - 0.15 + 0.01


@pytest.mark.slow
def test_a_map_is_loaded_by_name_or_from_a_picture(page: Any, browser: Any, tmp_path: Path) -> None:
    server = page("open")
    assert pixel(browser, 4.5, 3.0) == [255, 255, 255]
    choose(browser, "load-name", "u_trap")
    browser.find_element("id", "load").click()
    message(browser, "loaded u_trap")
    until(lambda: pixel(browser, 4.5, 3.0) == [0, 0, 0], what="the U's bottom drawn on the canvas")
    assert np.allclose(server.studio.state()["map"]["target"], builtin_map("u_trap").target, atol=0.02)
    picture = save_png(builtin_map("corridor"), tmp_path / "corridor.png")
    browser.find_element("id", "load-file").send_keys(str(picture))
    message(browser, "map accepted")
    until(lambda: pixel(browser, 4.0, 2.3) == [0, 0, 0], what="the corridor's wall drawn on the canvas")
    assert pixel(browser, 4.0, 0.5) == [230, 200, 60]  # its sand
    assert len(server.studio.car_map.sand) > 0 and pixel(browser, 4.5, 3.0) == [255, 255, 255]


def live_frame(browser: Any) -> bytes:
    until(
        lambda: browser.execute_script("return document.getElementById('live').naturalWidth > 0"), what="the live view"
    )
    return browser.find_element("id", "live").screenshot_as_png


@pytest.mark.slow
def test_the_live_view_moves_while_a_model_drives_and_stands_still_without(
    page: Any, browser: Any, zoo_model: Path
) -> None:
    page("open")
    first = live_frame(browser)
    time.sleep(0.5)
    assert live_frame(browser) == first  # no model: the map and the car at its start
    page("open", model=load_car_model(zoo_model))
    first = live_frame(browser)
    until(lambda: live_frame(browser) != first, 10, "a new frame of the driving car")
    angles = [float(a) for a in load_car_model(zoo_model).env_kwargs.get("sonar_angles", (0.0, 45.0, -45.0))]
    sonars = until(
        lambda: (text := browser.find_element("id", "sonars").text).count(" m") == len(angles) and text,
        what="the sonars",
    )
    readings = [item.split("°: ") for item in sonars.split(", ")]  # "30°: 1.23 m" each, in the model's order
    assert [float(angle) for angle, _ in readings] == angles
    assert all(0 <= float(distance.strip(" m")) <= 2.0 for _, distance in readings)
    assert "a2c (SonarCar-v0)" in browser.find_element("id", "model-name").text
    steps = browser.find_element("id", "train-steps")
    steps.clear()
    steps.send_keys("200")
    browser.find_element("id", "train").click()
    message(browser, "trained 256 steps")  # whole rollouts of 64
    assert browser.find_element("id", "progress-text").text == "200 / 200 done"


@pytest.mark.slow
def test_bad_input_is_named_on_the_page_and_the_server_goes_on(
    page: Any, browser: Any, tmp_path: Path, cartpole_model: Path
) -> None:
    server = page("open", models=offered_models([cartpole_model]))
    stroke(browser, "wall", [(0.8, 3.0), (1.2, 3.0)], brush=8)
    message(browser, "the start (1.01, 3.01) m is inside a wall")
    stroke(browser, "erase", [(0.6, 3.0), (1.4, 3.0)], brush=12)
    message(browser, "map accepted")
    stroke(browser, "wall", [(6.0, 5.99), (6.0, 3.0), (6.0, 0.01)])
    message(browser, "the target cannot be reached")
    stroke(browser, "erase", [(6.0, 5.99), (6.0, 0.01)], brush=8)
    message(browser, "map accepted")
    choose(browser, "model-name-choice", str(cartpole_model))
    browser.find_element("id", "model-algo").send_keys("a2c")
    browser.find_element("id", "load-model").click()
    text = message(browser, "trained for another world")
    assert "Discrete(2)" in text and browser.find_element("id", "message").get_attribute("class") == "error"
    browser.find_element("id", "train").click()
    message(browser, "no model to train")
    state = get_json(server, "/api/state")
    assert state["model"] is None and state["map"]["target"][0] == pytest.approx(7.01)
    stroke(browser, "target", [(5.0, 4.0)])
    message(browser, "map accepted")
    assert server.studio.car_map.target == pytest.approx((5.01, 4.01), abs=0.02)


@pytest.mark.slow
def test_the_command_serves_the_page_on_this_machine_only_and_stops_on_ctrl_c(tmp_path: Path) -> None:
    import signal

    from tests.local_servers import free_port, studio_address

    port, new_map = free_port(), tmp_path / "new.png"
    command = [sys.executable, "-m", "sb3_selfreflect", "car-studio", "--port", str(port), "--map", str(new_map)]
    command += ["--model", str(tmp_path / "missing.zip")]
    studio = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    try:
        lines, printed = studio_address(studio)
        assert printed.group(2) == str(port)
        assert any("--model: model" in line and "no such file" in line for line in lines)
        token = {"X-Studio-Token": printed.group(3)}
        state = json.loads(
            urllib.request.urlopen(
                urllib.request.Request(f"http://127.0.0.1:{port}/api/state", headers=token), timeout=5
            ).read()
        )
        files = json.loads(
            urllib.request.urlopen(f"http://127.0.0.1:{port}/api/files?token={printed.group(3)}", timeout=5).read()
        )
        assert "no such file" in state["notice"] and state["notice_kind"] == "error"
        assert files["save_name"] == "new.png" and files["models"] == [str(tmp_path / "missing.zip")]
        assert b"Car studio" in urllib.request.urlopen(printed.group(1), timeout=5).read()
        studio.send_signal(signal.SIGINT)
        assert studio.wait(timeout=30) == 0
    finally:
        studio.kill()
