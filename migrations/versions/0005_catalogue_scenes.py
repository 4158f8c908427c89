"""scenes added to the catalogue in the database (`tidysim scenes add`)

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-16 02:20:00
"""

from alembic import op
import sqlalchemy as sa

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("scenes") as batch:
        batch.add_column(sa.Column("catalogued_at", sa.DateTime(timezone=True), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("scenes") as batch:
        batch.drop_column("catalogued_at")
