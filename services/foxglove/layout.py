"""The Foxglove layout shipped in ``docs/foxglove-layout.json``, built with foxglove-sdk's layout types.

``python -m services.foxglove.layout [--site S] [--sensor ID]`` prints it; the tests check the shipped
file is what this prints for the demo (site ``demo``, sensor ``vlp16``), so the two never drift apart.
A 3D panel on the site frame (clouds coloured by intensity, the scene, the tf tree), plots of the counts
and of the ages the viewer measures, and a Raw Messages panel on the track list.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

import foxglove.layouts as fl

from services.foxglove.core import SCENE_TOPIC, SITE_FRAME, STATS_TOPIC, cloud_topic, json_topic
from shared.topics import DEFAULT_SITE, Topics


def layout(site: str = DEFAULT_SITE, sensors: Sequence[str] = ("vlp16",)) -> fl.Layout:
    topics = Topics(site)
    three_d = fl.ThreeDeePanel(
        title="site",
        config=fl.ThreeDeeConfig(
            follow_tf=SITE_FRAME,
            fixed_frame=SITE_FRAME,
            follow_mode="follow-none",
            camera_state=fl.ThreeDeeCameraState(distance=40.0, perspective=True, phi=50.0),
            topics={
                SCENE_TOPIC: fl.BaseRendererSceneUpdateTopicSettings(visible=True),
                **{
                    cloud_topic(s): fl.BaseRendererPointCloudTopicSettings(
                        visible=True, point_size=2.0, color_mode="colormap", color_field="intensity"
                    )
                    for s in sensors
                },
            },
        ),
    )
    counts = fl.PlotPanel(
        title="counts",
        config=fl.PlotConfig(
            paths=[
                fl.PlotSeries(value=f"{STATS_TOPIC}.{field}", label=field, enabled=True)
                for field in ("tracks", "confirmed", "headsets", "calibrated", "hazard_items", "hazards_high")
            ],
            show_legend=True,
        ),
    )
    ages = fl.PlotPanel(
        title="ages at the viewer (ms)",
        config=fl.PlotConfig(
            paths=[
                fl.PlotSeries(value=f"{STATS_TOPIC}.track_age_ms", label="track list", enabled=True),
                fl.PlotSeries(
                    value=f"{STATS_TOPIC}.hazards_data_age_ms", label="hazards' data", enabled=True
                ),
            ],
            show_legend=True,
        ),
    )
    raw = fl.RawMessagesPanel(
        title="tracks", config=fl.RawMessagesConfig(topic_path=json_topic(topics.tracks()))
    )
    side = fl.SplitContainer(
        direction="column",
        items=[fl.SplitItem(proportion=1, content=p) for p in (counts, ages, raw)],
    )
    return fl.Layout(
        content=fl.SplitContainer(
            direction="row",
            items=[fl.SplitItem(proportion=2, content=three_d), fl.SplitItem(proportion=1, content=side)],
        )
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.foxglove.layout", description=__doc__)
    parser.add_argument("--site", default=DEFAULT_SITE)
    parser.add_argument("--sensor", action="append", help="a sensor whose cloud is shown (repeatable)")
    args = parser.parse_args(argv)
    sys.stdout.write(layout(args.site, args.sensor or ["vlp16"]).to_json() + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
