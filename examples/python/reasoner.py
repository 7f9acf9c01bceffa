"""A Python reasoner: answers the reasoning stage's VLM requests from a function.

The reasoning stage (``cgfm-reasoning`` with ``CGFM_REASONER=vlm``) asks an
OpenAI-compatible ``/v1/chat/completions`` server three kinds of question
(config/prompts: selection, decision, verification). This script is such a server on
loopback, and ``answer(system, user, images)`` is the whole reasoner: replace it with a
call into any Python model (a VLM wrapper, a planner, rules).

    .venv/bin/python examples/python/reasoner.py --port 8765 &
    cgfm demo --seed 1 --reasoner vlm --vlm-url http://127.0.0.1:8765/v1

The answer must end with the line the prompt asks for ("Answer: ..."); the stage's parser
(crates/reason/src/parse.rs) rejects anything else and retries.
"""

from __future__ import annotations

import argparse
import json
import sys
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any


def answer(system: str, user: str, images: int) -> str:
    """The reasoner. This one: select nothing, verify yes, otherwise explore."""
    if "verifying whether a robot has reached its goal" in system:
        return "The candidate matches the goal.\nAnswer: Yes"
    if "Reply with object IDs only" in system:
        return "Answer: None"
    return "Nothing here is clearly the goal.\nAnswer: Explore"


def split_messages(request: dict[str, Any]) -> tuple[str, str, int]:
    """System text, user text and the number of images of one chat request."""
    system, user, images = [], [], 0
    for message in request.get("messages", []):
        content = message.get("content", "")
        parts = content if isinstance(content, list) else [{"type": "text", "text": content}]
        for part in parts:
            if part.get("type") == "image_url":
                images += 1
            elif part.get("type") == "text":
                (system if message.get("role") == "system" else user).append(part.get("text", ""))
    return "\n".join(system), "\n".join(user), images


class Handler(BaseHTTPRequestHandler):
    def do_POST(self) -> None:  # noqa: N802 - http.server's name
        if not self.path.endswith("/chat/completions"):
            self.send_error(404, f"no such endpoint {self.path}")
            return
        length = int(self.headers.get("content-length", "0"))
        try:
            request = json.loads(self.rfile.read(length))
        except json.JSONDecodeError as error:
            self.send_error(400, f"request is not JSON: {error}")
            return
        content = answer(*split_messages(request))
        body = json.dumps(
            {
                "id": "chatcmpl-python",
                "object": "chat.completion",
                "model": "python",
                "choices": [
                    {"index": 0, "message": {"role": "assistant", "content": content}, "finish_reason": "stop"}
                ],
                "usage": {"prompt_tokens": 0, "completion_tokens": 0, "total_tokens": 0},
            }
        ).encode()
        self.send_response(200)
        self.send_header("content-type", "application/json")
        self.send_header("content-length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 - http.server's name
        sys.stderr.write("reasoner: " + format % args + "\n")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--port", type=int, default=8765)
    args = parser.parse_args()
    server = ThreadingHTTPServer(("127.0.0.1", args.port), Handler)
    print(f"reasoner: answering on http://127.0.0.1:{args.port}/v1/chat/completions", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
