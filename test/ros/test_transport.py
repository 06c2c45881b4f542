"""Large images over best effort between two processes: the shipped Fast DDS profile on the
publisher carries 1280x720 rgb8 frames; without it the counts are recorded as evidence only."""

import json
import os
import subprocess
import sys
import xml.etree.ElementTree as ET

from relformer_ros import fastdds_profile

WIDTH, HEIGHT, FRAMES, RATE_HZ = 1280, 720, 60, 20.0
SUB_TIMEOUT_S = 20.0

_PUB = (
    "import dataclasses, json; from relformer_ros.ros.image_stream import publish_images; "
    f"print(json.dumps(dataclasses.asdict(publish_images({WIDTH}, {HEIGHT}, {FRAMES}, {RATE_HZ}))))"
)
_SUB = (
    "import dataclasses, json; from relformer_ros.ros.image_stream import count_images; "
    f"print(json.dumps(dataclasses.asdict(count_images({SUB_TIMEOUT_S}))))"
)


def _without_profile(env):
    return {k: v for k, v in env.items() if k not in fastdds_profile.PROFILE_VARS}


def _stream(pub_env, sub_env):
    """(publisher's report, counter's report) of one stream between two processes."""
    sub = subprocess.Popen(
        [sys.executable, "-c", _SUB], env=sub_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    try:
        pub = subprocess.run(
            [sys.executable, "-c", _PUB], env=pub_env, capture_output=True, text=True, timeout=40
        )
        out, err = sub.communicate(timeout=SUB_TIMEOUT_S + 10)
    finally:
        if sub.poll() is None:
            sub.kill()
            sub.wait()
    assert pub.returncode == 0, pub.stderr[-2000:]
    assert sub.returncode == 0, err.decode()[-2000:]
    return json.loads(pub.stdout.strip().splitlines()[-1]), json.loads(
        out.decode().splitlines()[-1]
    )


def test_profile_is_shipped_and_names_a_large_shared_memory_segment():
    path = fastdds_profile.profile_path()
    assert path.name == "fastdds_large_images.xml" and path.is_file()
    ns = {"f": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    root = ET.parse(path).getroot()
    descriptors = {
        d.findtext("f:transport_id", namespaces=ns): d
        for d in root.findall("f:transport_descriptors/f:transport_descriptor", ns)
    }
    types = {i: d.findtext("f:type", namespaces=ns) for i, d in descriptors.items()}
    assert sorted(types.values()) == ["SHM", "UDPv4"]
    shm = next(d for d in descriptors.values() if d.findtext("f:type", namespaces=ns) == "SHM")
    assert 8 << 20 <= int(shm.findtext("f:segment_size", namespaces=ns)) <= 64 << 20
    participant = root.find("f:participant", ns)
    assert participant.get("is_default_profile") == "true"
    used = [t.text for t in participant.findall("f:rtps/f:userTransports/f:transport_id", ns)]
    assert sorted(used) == sorted(descriptors)
    assert participant.findtext("f:rtps/f:useBuiltinTransports", namespaces=ns) == "false"


def test_env_sets_the_profile_unless_the_user_named_one(monkeypatch):
    env = fastdds_profile.large_images_env({"PATH": "/bin"})
    path = str(fastdds_profile.profile_path())
    assert env == {"PATH": "/bin", **dict.fromkeys(fastdds_profile.PROFILE_VARS, path)}
    mine = {"FASTRTPS_DEFAULT_PROFILES_FILE": "/etc/mine.xml"}
    assert fastdds_profile.large_images_env(mine) == mine
    for var in fastdds_profile.PROFILE_VARS:
        monkeypatch.delenv(var, raising=False)
    with fastdds_profile.large_images_profile():
        assert os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] == path
    assert "FASTRTPS_DEFAULT_PROFILES_FILE" not in os.environ
    monkeypatch.setenv("FASTDDS_DEFAULT_PROFILES_FILE", "/etc/mine.xml")
    with fastdds_profile.large_images_profile():
        assert "FASTRTPS_DEFAULT_PROFILES_FILE" not in os.environ


def test_1280x720_best_effort_arrives_with_the_profile_on_the_publisher(ros_env):
    plain = _without_profile(ros_env)
    plain.pop("RMW_FASTRTPS_USE_QOS_FROM_XML", None)
    published, counted = _stream(fastdds_profile.large_images_env(plain), plain)
    assert published["matched"] and published["nbytes"] == WIDTH * HEIGHT * 3
    assert counted["published"] == FRAMES
    print(f"with the profile: {counted['received']} of {FRAMES} frames")
    assert counted["received"] >= 0.95 * FRAMES


def test_1280x720_best_effort_without_the_profile_is_recorded(ros_env):
    """Evidence only: how many frames Fast DDS's defaults deliver depends on the machine."""
    plain = _without_profile(ros_env)
    published, counted = _stream(plain, plain)
    assert published["matched"] and counted["published"] == FRAMES
    print(f"without the profile: {counted['received']} of {FRAMES} frames")
