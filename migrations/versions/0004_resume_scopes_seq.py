"""Prolific study/session ids, study-scoped researcher keys, 64-bit autosave seq

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-16 02:10:00
"""

from alembic import op
import sqlalchemy as sa

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("participants") as batch:
        batch.add_column(sa.Column("prolific_study_id", sa.String(length=100), nullable=True))
        batch.add_column(sa.Column("prolific_session_id", sa.String(length=100), nullable=True))
    with op.batch_alter_table("api_keys") as batch:
        batch.add_column(sa.Column("studies", sa.JSON(), nullable=True))
    with op.batch_alter_table("arrangements") as batch:
        batch.alter_column("seq", type_=sa.BigInteger(), existing_type=sa.Integer(), existing_nullable=False)


def downgrade() -> None:
    with op.batch_alter_table("arrangements") as batch:
        batch.alter_column("seq", type_=sa.Integer(), existing_type=sa.BigInteger(), existing_nullable=False)
    with op.batch_alter_table("api_keys") as batch:
        batch.drop_column("studies")
    with op.batch_alter_table("participants") as batch:
        batch.drop_column("prolific_session_id")
        batch.drop_column("prolific_study_id")
