"""researchers' test runs; consent versions

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-23 17:30:00

A participant may be a researcher's test run ("Try the study" on the dashboard): left out of summaries and
exports unless asked for. Every text of a study's consent is kept as a numbered version, and each participant
records the version they agreed to. Existing studies get their current consent text as version 1; existing
participants' version stays unknown (NULL): which text they saw was not recorded.
"""

from alembic import op
import sqlalchemy as sa

revision = "0008"
down_revision = "0007"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "consent_versions",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("study_id", sa.Integer(), nullable=False),
        sa.Column("version", sa.Integer(), nullable=False),
        sa.Column("text", sa.Text(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(["study_id"], ["studies.id"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id"),
        sa.UniqueConstraint("study_id", "version"),
    )
    op.create_index(op.f("ix_consent_versions_study_id"), "consent_versions", ["study_id"], unique=False)
    with op.batch_alter_table("participants", schema=None) as batch:
        batch.add_column(sa.Column("test_run", sa.Boolean(), nullable=False, server_default=sa.false()))
        batch.add_column(sa.Column("consent_version", sa.Integer(), nullable=True))
    # Each study's consent text so far: its version 1, as old as the study.
    op.execute(
        "INSERT INTO consent_versions (study_id, version, text, created_at) "
        "SELECT id, 1, COALESCE(consent_text, ''), created_at FROM studies"
    )


def downgrade() -> None:
    with op.batch_alter_table("participants", schema=None) as batch:
        batch.drop_column("consent_version")
        batch.drop_column("test_run")
    op.drop_index(op.f("ix_consent_versions_study_id"), table_name="consent_versions")
    op.drop_table("consent_versions")
