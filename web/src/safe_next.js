// Where the login may send the browser afterwards: a plain path of this site, nothing else
// (no open redirect). Refused: anything not starting with one "/", "//host" and
// "/\host" (browsers read both as another host), backslashes, spaces and control characters
// anywhere (a tab or newline is dropped by the URL parser: "/\t/host" is "//host"), schemes.
// What is left, "/" then only RFC 3986 path, query and fragment characters with no "//" or
// "/\" at the start, always resolves to this origin.
const PLAIN_PATH = /^\/(?![/\\])[A-Za-z0-9\-._~!$&'()*+,;=:@%/?#]*$/;

export function safeNext(next, fallback = "/live") {
  if (typeof next !== "string" || next.length === 0 || next.length > 2048) return fallback;
  return PLAIN_PATH.test(next) ? next : fallback;
}
