"""Health: the one route a load balancer or a poller calls; it touches nothing."""

from __future__ import annotations

from fastapi import APIRouter
from pydantic import BaseModel

from ..errors import ERRORS

router = APIRouter(tags=["health"], responses={k: ERRORS[k] for k in (400, 401)})


class Health(BaseModel):
    status: str


@router.get("/health")
async def health() -> Health:
    return Health(status="ok")
