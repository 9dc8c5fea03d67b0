// GET /v1/openapi.json: an OpenAPI 3.0 document of every /v1 route, its
// parameters, body fields and answers (server/README.md is the prose). A
// test checks its paths and methods against the route table
// (Server::api_routes), each path parameter's pattern being the route's.
#pragma once

#include <string>

namespace isocast::server {

const std::string& openapi_json();

}  // namespace isocast::server
