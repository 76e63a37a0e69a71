"""The REST API, one router per area. ``ROUTERS`` is mounted under /api behind the token by ``create_app``; a new
area adds its module here (see the README, "A route module")."""

from __future__ import annotations

from fastapi import APIRouter

from . import datasets, exports, health, jobs, page, posesets, programs, robots, scene, studies

ROUTERS: list[APIRouter] = [health.router, robots.router, posesets.router, datasets.router, jobs.router,
                            exports.router, scene.router, studies.router,
                            page.router, programs.router]
