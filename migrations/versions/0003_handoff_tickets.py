"""hand-off tickets in the database (several server processes)

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-14 03:50:00
"""

from alembic import op
import sqlalchemy as sa

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "handoff_tickets",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("ticket_hash", sa.String(length=64), nullable=False),
        sa.Column("kind", sa.String(length=20), nullable=False),
        sa.Column("study", sa.String(length=100), nullable=False),
        sa.Column("sealed_token", sa.String(length=200), nullable=False),
        sa.Column("expires_at", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("id"),
        sa.UniqueConstraint("ticket_hash"),
    )
    op.create_index(op.f("ix_handoff_tickets_expires_at"), "handoff_tickets", ["expires_at"], unique=False)


def downgrade() -> None:
    op.drop_index(op.f("ix_handoff_tickets_expires_at"), table_name="handoff_tickets")
    op.drop_table("handoff_tickets")
