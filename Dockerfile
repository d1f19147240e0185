# The sdpteam image used by docker-compose.yml: every role runs the same console script.
FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml README.md ./
COPY sdpteam ./sdpteam
COPY coordinator ./coordinator
COPY agents ./agents
COPY world ./world
COPY scenarios ./scenarios
RUN pip install --no-cache-dir -e .
ENTRYPOINT []
