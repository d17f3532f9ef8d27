"""Prometheus metrics, collected at scrape time from the store, the supervisor and
the runtime's shared memory."""

from fastapi import APIRouter
from fastapi.responses import Response
from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily

from cellctl.api.auth import READ, need
from cellctl.api.context import Cell, CellDep
from cellctl.supervisor import CellState

router = APIRouter(tags=["metrics"])


class CellCollector:
    def __init__(self, c: Cell):
        self.c = c

    def collect(self):
        c = self.c
        labels = ["line", "cell"]
        ids = [c.supervisor.cfg.cell.line, c.supervisor.cfg.cell.name]
        total = c.store.counters()
        cables = CounterMetricFamily("cellctl_cables", "cables that left the cell, by outcome",
                                     labels=[*labels, "outcome"])
        for outcome in ("soldered", "rejected", "aborted"):
            cables.add_metric([*ids, outcome], total[outcome])
        yield cables
        for name, key, doc in (("cellctl_regrasps", "regrasps", "wires re-grasped"),
                               ("cellctl_realigns", "realigns", "wires re-seated")):
            m = CounterMetricFamily(name, doc, labels=labels)
            m.add_metric(ids, total[key])
            yield m
        st = c.supervisor.status()
        state = GaugeMetricFamily("cellctl_state", "1 for the cell's present state",
                                  labels=[*labels, "state"])
        for s in CellState:
            state.add_metric([*ids, s.value], 1.0 if st["state"] == s.value else 0.0)
        yield state
        ready = GaugeMetricFamily("cellctl_ready", "drives and camera up", labels=labels)
        ready.add_metric(ids, 1.0 if st["ready"] else 0.0)
        yield ready
        view = c.supervisor.view
        loop = view.state() if view is not None else None
        if loop is not None:
            ticks = CounterMetricFamily("cellctl_loop_ticks", "control loop ticks", labels=labels)
            ticks.add_metric(ids, loop["tick"])
            yield ticks
            late = CounterMetricFamily("cellctl_loop_late_1ms",
                                       "ticks that started more than 1 ms late", labels=labels)
            late.add_metric(ids, loop["late_1ms"])
            yield late
            comp = GaugeMetricFamily("cellctl_loop_compute_seconds",
                                     "the newest tick's compute time", labels=labels)
            comp.add_metric(ids, loop["compute_us"] * 1e-6)
            yield comp
        if c.telemetry is not None:
            drop = CounterMetricFamily("cellctl_telemetry_dropped",
                                       "telemetry samples dropped (queue full)", labels=labels)
            drop.add_metric(ids, c.telemetry.dropped)
            yield drop


@router.get("/metrics", dependencies=[need(READ)], summary="Prometheus text format")
def metrics(c: CellDep):
    reg = CollectorRegistry(auto_describe=False)
    reg.register(CellCollector(c))
    return Response(generate_latest(reg), media_type=CONTENT_TYPE_LATEST)
