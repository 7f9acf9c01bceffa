//! The server side of the chat-completions protocol, as little of it as a stand-in needs:
//! read one HTTP/1.1 request with a `Content-Length` body, answer with a status and a
//! JSON body, close. The scripted VLM example and the tests that replay answers to
//! [`crate::VlmReasoner`] all serve through it, so that the client is always tested
//! against the same server behaviour. Not a web server: one request per connection, no
//! chunked bodies, no keep-alive.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;

/// One request as read from a connection.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LocalRequest {
    /// E.g. `POST /v1/chat/completions HTTP/1.1`, without the line end.
    pub request_line: String,
    pub body: Vec<u8>,
}

/// Reads the request line, the headers and the `Content-Length` bytes of body; `None`
/// when the connection breaks first or a header is malformed.
pub fn read_request(stream: &TcpStream) -> Option<LocalRequest> {
    let mut reader = BufReader::new(stream.try_clone().ok()?);
    let mut request_line = String::new();
    if reader.read_line(&mut request_line).ok()? == 0 {
        return None;
    }
    let mut content_length = 0usize;
    loop {
        let mut line = String::new();
        if reader.read_line(&mut line).ok()? == 0 {
            return None;
        }
        let line = line.trim_end();
        if line.is_empty() {
            break;
        }
        if let Some((name, value)) = line.split_once(':')
            && name.eq_ignore_ascii_case("content-length")
        {
            content_length = value.trim().parse().ok()?;
        }
    }
    let mut body = vec![0u8; content_length];
    reader.read_exact(&mut body).ok()?;
    Some(LocalRequest {
        request_line: request_line.trim_end().to_owned(),
        body,
    })
}

/// Writes a complete response (JSON content type, `Connection: close`); a client that
/// already went away is not an error here.
pub fn respond(stream: &mut TcpStream, status: u16, body: &str) {
    let response = format!(
        "HTTP/1.1 {status} X\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\
         Connection: close\r\n\r\n{body}",
        body.len()
    );
    let _ = stream.write_all(response.as_bytes());
}

/// A `chat.completion` body whose one choice says `content`, with the given usage.
pub fn completion(content: &str, prompt_tokens: u64, completion_tokens: u64) -> String {
    serde_json::json!({
        "id": "chatcmpl-local",
        "object": "chat.completion",
        "model": "local",
        "choices": [{
            "index": 0,
            "message": {"role": "assistant", "content": content},
            "finish_reason": "stop"
        }],
        "usage": {
            "prompt_tokens": prompt_tokens,
            "completion_tokens": completion_tokens,
            "total_tokens": prompt_tokens + completion_tokens
        }
    })
    .to_string()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::net::TcpListener;

    #[test]
    fn a_request_is_read_and_answered() {
        let listener = TcpListener::bind("127.0.0.1:0").expect("bind");
        let address = listener.local_addr().expect("addr");
        let server = std::thread::spawn(move || {
            let (mut stream, _) = listener.accept().expect("accept");
            let request = read_request(&stream).expect("request");
            respond(&mut stream, 200, &completion("Answer: Explore", 3, 2));
            request
        });
        let mut client = TcpStream::connect(address).expect("connect");
        client
            .write_all(b"POST /v1/chat/completions HTTP/1.1\r\ncontent-length: 4\r\n\r\n{\"a\"")
            .expect("send");
        let mut answer = String::new();
        client.read_to_string(&mut answer).expect("answer");
        let request = server.join().expect("server");
        assert_eq!(request.request_line, "POST /v1/chat/completions HTTP/1.1");
        assert_eq!(request.body, b"{\"a\"");
        assert!(answer.starts_with("HTTP/1.1 200 X\r\n"), "{answer}");
        let body = answer.split("\r\n\r\n").nth(1).expect("body");
        let json: serde_json::Value = serde_json::from_str(body).expect("json");
        assert_eq!(json["choices"][0]["message"]["content"], "Answer: Explore");
        assert_eq!(json["usage"]["total_tokens"], 5);
    }
}
