"""rating round names unique per study; the study setting "ask for a computer"

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-23 17:00:00

A rating round's name was unique across the database, so creating a round in one study told a key scoped to
that study which names other studies use. It is now unique within its study. Downgrading restores the
database-wide rule and fails if two studies use the same round name by then.
"""

from alembic import op
import sqlalchemy as sa

revision = "0007"
down_revision = "0006"
branch_labels = None
depends_on = None

# The constraint of 0002 has no name: PostgreSQL calls it rating_rounds_name_key; on SQLite the batch copy of
# the table reflects it under this naming convention so that it can be dropped by name.
_SQLITE_NAMES = {"uq": "uq_%(table_name)s_%(column_0_name)s"}


def _old_name_constraint() -> str:
    return "rating_rounds_name_key" if op.get_bind().dialect.name == "postgresql" else "uq_rating_rounds_name"


def upgrade() -> None:
    with op.batch_alter_table("studies", schema=None) as batch:
        batch.add_column(sa.Column("ask_for_computer", sa.Boolean(), nullable=False, server_default=sa.false()))
    with op.batch_alter_table("rating_rounds", schema=None, naming_convention=_SQLITE_NAMES) as batch:
        batch.drop_constraint(_old_name_constraint(), type_="unique")
        batch.create_unique_constraint("uq_rating_rounds_study_id_name", ["study_id", "name"])


def downgrade() -> None:
    with op.batch_alter_table("rating_rounds", schema=None, naming_convention=_SQLITE_NAMES) as batch:
        batch.drop_constraint("uq_rating_rounds_study_id_name", type_="unique")
        batch.create_unique_constraint(_old_name_constraint(), ["name"])
    with op.batch_alter_table("studies", schema=None) as batch:
        batch.drop_column("ask_for_computer")
