"""A `Scene` as ROS visualisation messages: one `visualization_msgs/MarkerArray` and one
`geometry_msgs/PoseStamped` per agent, all in frame `world` (the global state's frame) and
stamped with the step's sim time, so a marker can be matched to the state it shows.

Marker namespaces (ids from 0, stable over a run, so each publish replaces the last):

    agents        SPHERE per agent (id i), its colour, the simulator's radius
    agent_ids     TEXT_VIEW_FACING per agent (id i), the text "i", above the agent
    trails        LINE_STRIP per agent (id i), its positions this episode (from 2 points on)
    view_radius   CYLINDER per agent (id i), flat and faint (food-collection-sparse only)
    destinations / foods / prey / landmarks   SPHERE per entity (id j)

The messages are built once and only their stamps, positions and trails change
(`Painter.paint`); `RateLimit` keeps the bridge from publishing them more often than a
viewer needs (lockstep runs about 1000 steps/s).
"""

from __future__ import annotations

import math

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, PoseStamped
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from macfn_bridge.scene import Scene

FRAME = "world"
NS = 1_000_000_000
# render.py's palette, as RGB in [0, 1]
PALETTE = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
           (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]  # fmt: skip
GROUP_RGB = {"prey": (60, 170, 60)}  # everything else grey
GREY = (90, 90, 90)


def _color(rgb: tuple[int, int, int], alpha: float = 1.0) -> ColorRGBA:
    return ColorRGBA(r=rgb[0] / 255, g=rgb[1] / 255, b=rgb[2] / 255, a=alpha)


def _stamp(ns: int) -> Time:
    return Time(sec=ns // NS, nanosec=ns % NS)


class RateLimit:
    """True at most `hz` times per second of the clock it is given (the first call: True)."""

    def __init__(self, hz: float):
        if not hz > 0:
            raise ValueError(f"rate must be positive, got {hz}")
        self.period = 1.0 / hz
        self.last = -math.inf

    def due(self, now: float) -> bool:
        if now - self.last < self.period:
            return False
        self.last = now
        return True


class Painter:
    """The messages of one scene; `paint(stamp_ns)` updates them in place and returns them."""

    def __init__(self, scene: Scene):
        self.scene = scene
        lay = scene.layout
        r = lay.agent_radius
        self.markers = MarkerArray()
        self.agents = [self._marker("agents", i, Marker.SPHERE, _color(PALETTE[i % len(PALETTE)]), 2 * r) for i in range(lay.n_agents)]
        self.ids = [self._marker("agent_ids", i, Marker.TEXT_VIEW_FACING, _color((0, 0, 0)), 2 * r) for i in range(lay.n_agents)]
        for i, m in enumerate(self.ids):
            m.text = str(i)
        self.trails = [self._marker("trails", i, Marker.LINE_STRIP, _color(PALETTE[i % len(PALETTE)], 0.8), r / 3) for i in range(lay.n_agents)]
        self.views: list[Marker] = []
        if lay.view_radius is not None:
            d = 2 * lay.view_radius
            for i in range(lay.n_agents):
                m = self._marker("view_radius", i, Marker.CYLINDER, _color(PALETTE[i % len(PALETTE)], 0.12), d)
                m.scale.z = 0.001
                self.views.append(m)
        self.entities: list[tuple[Marker, int, int]] = []  # (marker, group, index in the group)
        for g, group in enumerate(lay.groups):
            for j in range(len(group.fixed) + len(group.xy)):
                m = self._marker(group.name, j, Marker.SPHERE, _color(GROUP_RGB.get(group.name, GREY)), 2 * group.radius)
                self.entities.append((m, g, j))
        self.markers.markers = [*self.agents, *self.ids, *self.trails, *self.views, *(m for m, _, _ in self.entities)]
        self.poses = [PoseStamped() for _ in range(lay.n_agents)]
        for p in self.poses:
            p.header.frame_id = FRAME
            p.pose.orientation.w = 1.0

    @staticmethod
    def _marker(ns: str, i: int, kind: int, color: ColorRGBA, size: float) -> Marker:
        m = Marker()
        m.header.frame_id = FRAME
        m.ns, m.id, m.type, m.action = ns, i, kind, Marker.ADD
        m.pose.orientation.w = 1.0
        m.scale.x = m.scale.y = m.scale.z = size
        m.color = color
        return m

    def paint(self, stamp_ns: int) -> tuple[MarkerArray, list[PoseStamped]]:
        """The markers and poses of the scene's last state (the end of every trail)."""
        stamp = _stamp(stamp_ns)
        lay, trails = self.scene.layout, self.scene.trails
        for m in self.markers.markers:
            m.header.stamp = stamp
        positions = [t[-1] if t else (0.0, 0.0) for t in trails]
        for i, (x, y) in enumerate(positions):
            for m in (self.agents[i], *(self.views[i : i + 1])):
                m.pose.position.x, m.pose.position.y = x, y
            self.ids[i].pose.position.x, self.ids[i].pose.position.y = x, y
            self.ids[i].pose.position.z = 2 * lay.agent_radius
            tr = trails[i]
            self.trails[i].points = [Point(x=a, y=b) for a, b in tr] if len(tr) > 1 else []
        where = self.scene.entities()
        for m, g, j in self.entities:
            if j < len(where[g]):
                m.pose.position.x, m.pose.position.y = where[g][j]
        for p, (x, y), yaw in zip(self.poses, positions, self.scene.headings()):
            p.header.stamp = stamp
            p.pose.position.x, p.pose.position.y = x, y
            p.pose.orientation.z, p.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
        return self.markers, self.poses
