from __future__ import annotations

from pydantic import BaseModel, Field


class SessionPublic(BaseModel):
    token_required: bool = Field(description="Whether this server checks an access token.")
    cookie: bool = Field(description="Whether the response set the session cookie (token mode only).")
