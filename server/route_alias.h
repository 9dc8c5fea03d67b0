// Routing by URL alone (issue 17): every request that concerns one volume
// can carry the volume id in its path, so a balancer in front of several
// nodes (HAProxy `balance uri depth 3`, `hash-type consistent`; see
// deploy/haproxy.cfg.in) sends all of one volume's requests to one node,
// where its shells and frames are cached.
//
// The prefixed form is rewritten by the HTTP front (server/http_guard.h)
// before cpp-httplib routes the request, to the route the service already
// has, which stays reachable as it was (the single-node alias):
//
//   POST /v1/volumes/{vid}                           -> POST /v1/volumes (the load;
//        the source must still give {vid}: else 409 "volume_changed", not loaded)
//   POST /v1/volumes/{vid}/renders                   -> POST /v1/renders
//   GET  /v1/volumes/{vid}/renders/{rid}             -> GET  /v1/renders/{rid}
//   GET  /v1/volumes/{vid}/renders/{rid}/image.png   -> GET  /v1/renders/{rid}/image.png
//   GET  /v1/volumes/{vid}/renders/{rid}/depth.exr   -> GET  /v1/renders/{rid}/depth.exr
//   GET  /v1/volumes/{vid}/renders/{rid}/depth?x=&y= -> GET  /v1/renders/{rid}/depth?x=&y=
//   POST /v1/volumes/{vid}/renders/{rid}/composite   -> POST /v1/renders/{rid}/composite
//   POST /v1/volumes/{vid}/shells                    -> POST /v1/shells
//   POST /v1/volumes/{vid}/projections               -> POST /v1/projections
//
// (`GET /v1/volumes/{vid}` has the id in its path already.) Other methods
// are rewritten the same way, so they get the target's 405 with Allow. For
// the routes whose body names the volume (renders, shells, projections), a
// JSON object body's "volume" must equal {vid} (else 400 naming the field
// "volume") and is inserted when missing; a body that is not a JSON object
// is left for the handler to refuse in its usual words. For the render-id
// routes {vid} is kept for the handler (path_volume below): a render of
// another volume is as unknown there as one never made (404, "code":
// "render_unknown").
#pragma once

#include <string>

namespace isocast::server {

struct RouteRewrite {
  bool rewritten = false;      // the target is the prefixed form
  std::string target;          // the request target to route (path and query)
  std::string volume;          // {vid}, when rewritten
  bool body_changed = false;   // "volume" inserted into the body
  std::string body;            // the body to hand on (when body_changed)
  int status = 0;              // non-zero: refuse with this status
  std::string error, field;    // the refusal's message and field
};

// The rewrite of one request (method, target as in the request line, body
// as decoded). Untouched targets come back with rewritten false.
RouteRewrite rewrite_volume_route(const std::string& method, const std::string& target, const std::string& body);

// The {vid} of the prefixed request this thread is handling ("" for the
// unprefixed form or outside a handler). Set by the HTTP front around the
// handler; the string given must outlive the handler (the front's own), and
// "" clears it.
const std::string& path_volume();
void set_path_volume(const std::string& volume);

// True when a stored render of `volume` may answer the current request:
// the request named no volume in its path, or this one.
bool path_volume_allows(const std::string& volume);

}  // namespace isocast::server
