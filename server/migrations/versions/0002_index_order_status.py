"""An index on orders.status: the runner asks for the next queued order every half second, and
GET /api/orders filters by status.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-24
"""

from __future__ import annotations

from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_index("ix_orders_status", "orders", ["status"])


def downgrade() -> None:
    op.drop_index("ix_orders_status", table_name="orders")
