"""model files in the database, rate counts and server hosts (several hosts on one database)

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-16 02:30:00
"""

from pathlib import Path

from alembic import op
import sqlalchemy as sa

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None


def upgrade() -> None:
    files = op.create_table(
        "model_files",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("model_version_id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=200), nullable=False),
        sa.Column("content", sa.LargeBinary(), nullable=False),
        sa.ForeignKeyConstraint(["model_version_id"], ["model_versions.id"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id"),
        sa.UniqueConstraint("model_version_id", "name"),
    )
    op.create_index(op.f("ix_model_files_model_version_id"), "model_files", ["model_version_id"], unique=False)
    op.create_table(
        "rate_counts",
        sa.Column("key", sa.String(length=100), nullable=False),
        sa.Column("minute", sa.Integer(), nullable=False),
        sa.Column("count", sa.Integer(), nullable=False),
        sa.PrimaryKeyConstraint("key", "minute"),
    )
    op.create_table(
        "server_hosts",
        sa.Column("host_id", sa.String(length=200), nullable=False),
        sa.Column("api_url", sa.String(length=500), nullable=False),
        sa.Column("started_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("last_seen", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("host_id"),
    )
    # Versions registered before: their files, from this host's model store, where still present.
    connection = op.get_bind()
    for version_id, checkpoint in connection.execute(sa.text("SELECT id, checkpoint_path FROM model_versions")):
        folder = Path(checkpoint).parent
        rows = (
            [
                {"model_version_id": version_id, "name": p.name, "content": p.read_bytes()}
                for p in sorted(folder.iterdir())
                if p.is_file()
            ]
            if folder.is_dir()
            else []
        )
        if rows:
            connection.execute(files.insert(), rows)


def downgrade() -> None:
    op.drop_table("server_hosts")
    op.drop_table("rate_counts")
    op.drop_index(op.f("ix_model_files_model_version_id"), table_name="model_files")
    op.drop_table("model_files")
