"""researcher keys: when each was last used

Revision ID: 0009
Revises: 0008
Create Date: 2027-01-04 10:00:00

A researcher key records when it last authenticated a request (`last_used_at`, to the minute: a key's
use is written at most once a minute). NULL: never used since the column exists.
"""

from alembic import op
import sqlalchemy as sa

revision = "0009"
down_revision = "0008"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("api_keys", schema=None) as batch:
        batch.add_column(sa.Column("last_used_at", sa.DateTime(timezone=True), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("api_keys", schema=None) as batch:
        batch.drop_column("last_used_at")
