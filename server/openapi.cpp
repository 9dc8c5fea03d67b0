#include "server/openapi.h"

namespace isocast::server {

const std::string& openapi_json() {
  static const std::string doc = R"json({
  "openapi": "3.0.3",
  "info": {"title": "isocast serve", "version": "1",
           "description": "Iso-surface rendering of CT/MR volumes (server/README.md). Every refusal is an Error naming its field. Every answer carries X-Request-Id (the client's own when sane, else a new one) and X-Isocast-Node; origins of cors_origins get CORS headers and their preflight OPTIONS 204."},
  "components": {
    "schemas": {
      "Error": {"type": "object", "required": ["error", "field"],
                "properties": {"error": {"type": "string"}, "field": {"type": "string", "nullable": true}}},
      "Health": {"type": "object", "required": ["status", "version", "uptime_s", "node"], "properties": {
        "status": {"type": "string", "enum": ["ok"]}, "version": {"type": "string", "description": "the isocast release (CMake project version)"},
        "uptime_s": {"type": "number", "description": "seconds since the server started, to the millisecond"},
        "node": {"type": "string", "description": "node_name, as X-Isocast-Node"}}},
      "VolumeSummary": {"type": "object", "properties": {
        "id": {"type": "string"}, "name": {"type": "string"}, "source": {"type": "string"},
        "status": {"type": "string", "enum": ["unloaded", "loading", "ready", "failed", "gone"]},
        "progress": {"type": "number"}, "stage": {"type": "string"}, "error": {"type": "string"}}},
      "Series": {"type": "object", "properties": {
        "uid": {"type": "string", "nullable": true}, "number": {"type": "integer", "nullable": true},
        "dims": {"type": "array", "items": {"type": "integer"}}, "spacing": {"type": "array", "items": {"type": "number"}},
        "affine": {"type": "array"}, "modality": {"type": "string"}, "description": {"type": "string"},
        "type": {"type": "string"}, "files": {"type": "integer"}, "confidence": {"type": "string"},
        "warnings": {"type": "array", "items": {"type": "string"}}, "problems": {"type": "array", "items": {"type": "string"}}}},
      "Scene": {"type": "object", "description": "render/scene_json.h, plus volume, quality, client, viewport",
                "properties": {"volume": {"type": "string"}, "quality": {"type": "string", "enum": ["interactive", "still"]},
                               "client": {"type": "string"}, "session": {"type": "string"},
                               "viewport": {"type": "array", "items": {"type": "integer"}},
                               "width": {"type": "integer"}, "height": {"type": "integer"}, "camera": {"type": "object"},
                               "tissues": {"type": "array"}, "filter": {"type": "object"}, "layers": {"type": "integer"},
                               "light": {"type": "object"}, "cut_planes": {"type": "array"}},
                "required": ["volume"]}
    },
    "responses": {
      "Refused": {"description": "refused (4xx/5xx)", "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Error"}}}},
      "Frame": {"description": "the frame, by Accept (image/png or image/jpeg)",
                "content": {"image/png": {"schema": {"type": "string", "format": "binary"}},
                            "image/jpeg": {"schema": {"type": "string", "format": "binary"}}}},
      "Json": {"description": "JSON", "content": {"application/json": {"schema": {"type": "object"}}}}
    },
    "parameters": {
      "render": {"name": "id", "in": "path", "required": true, "schema": {"type": "string", "pattern": "[0-9a-f]{16}"}}
    }
  },
  "paths": {
    "/v1/health": {"get": {"summary": "the balancer's check: no token, no worker; 503 while draining",
      "responses": {"200": {"description": "up", "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Health"}}}},
                    "503": {"$ref": "#/components/responses/Refused"}}}},
    "/v1/metrics": {"get": {"summary": "counters (server/README.md)", "responses": {"200": {"description": "counters",
      "content": {"application/json": {"schema": {"type": "object", "properties": {
        "volumes": {"type": "object", "properties": {
          "ready": {"type": "integer"}, "loading": {"type": "integer"}, "max_volumes": {"type": "integer"},
          "bytes": {"type": "integer", "description": "the ready volumes' samples and range trees"},
          "reserved_bytes": {"type": "integer", "description": "what the loads in flight reserved for their samples (from their headers) before allocating them; bytes + reserved_bytes is kept within budget_bytes"},
          "budget_bytes": {"type": "integer", "description": "volume_cache_mb; 0: none"},
          "bytes_by_id": {"type": "object", "additionalProperties": {"type": "integer"}}}}}}}}}}}},
    "/v1/openapi.json": {"get": {"summary": "this document", "responses": {"200": {"$ref": "#/components/responses/Json"}}}},
    "/v1/series": {"get": {"summary": "the series of a file or folder under the data folder, headers only",
      "parameters": [{"name": "path", "in": "query", "required": true, "schema": {"type": "string"}}],
      "responses": {"200": {"description": "by SeriesNumber", "content": {"application/json": {"schema": {"type": "object",
                      "properties": {"series": {"type": "array", "items": {"$ref": "#/components/schemas/Series"}}, "unreadable": {"type": "array", "items": {"type": "string"}},
                        "folders": {"type": "array", "items": {"type": "string"}}, "volume_files": {"type": "array", "items": {"type": "string"}}}}}}},
                    "400": {"$ref": "#/components/responses/Refused"}, "403": {"$ref": "#/components/responses/Refused"},
                    "404": {"$ref": "#/components/responses/Refused"}, "422": {"$ref": "#/components/responses/Refused"}}}},
    "/v1/studies": {"get": {"summary": "QIDO-RS studies of the DICOMweb source",
      "parameters": [
        {"name": "PatientID", "in": "query", "schema": {"type": "string"}}, {"name": "PatientName", "in": "query", "schema": {"type": "string"}},
        {"name": "PatientBirthDate", "in": "query", "schema": {"type": "string"}}, {"name": "StudyDate", "in": "query", "schema": {"type": "string"}},
        {"name": "StudyTime", "in": "query", "schema": {"type": "string"}}, {"name": "AccessionNumber", "in": "query", "schema": {"type": "string"}},
        {"name": "ModalitiesInStudy", "in": "query", "schema": {"type": "string"}}, {"name": "StudyInstanceUID", "in": "query", "schema": {"type": "string"}},
        {"name": "StudyID", "in": "query", "schema": {"type": "string"}}, {"name": "ReferringPhysicianName", "in": "query", "schema": {"type": "string"}},
        {"name": "StudyDescription", "in": "query", "schema": {"type": "string"}}, {"name": "limit", "in": "query", "schema": {"type": "string"}},
        {"name": "offset", "in": "query", "schema": {"type": "string"}}, {"name": "fuzzymatching", "in": "query", "schema": {"type": "string"}}],
      "responses": {"200": {"$ref": "#/components/responses/Json"}, "400": {"$ref": "#/components/responses/Refused"},
                    "403": {"$ref": "#/components/responses/Refused"}, "502": {"$ref": "#/components/responses/Refused"}}}},
    "/v1/studies/{study}/series": {"get": {"summary": "QIDO-RS series of a study, by SeriesNumber",
      "parameters": [{"name": "study", "in": "path", "required": true, "schema": {"type": "string", "pattern": "[0-9.]+"}}],
      "responses": {"200": {"$ref": "#/components/responses/Json"}, "400": {"$ref": "#/components/responses/Refused"},
                    "403": {"$ref": "#/components/responses/Refused"}, "502": {"$ref": "#/components/responses/Refused"}}}},
    "/v1/volumes": {
      "get": {"summary": "every volume", "responses": {"200": {"description": "summaries", "content": {"application/json": {"schema": {"type": "array", "items": {"$ref": "#/components/schemas/VolumeSummary"}}}}}}},
      "post": {"summary": "add a volume: a path of the data folder (with a series choice), an Orthanc or a DICOMweb series",
        "requestBody": {"required": true, "content": {"application/json": {"schema": {"type": "object", "properties": {
          "path": {"type": "string"},
          "series": {"oneOf": [{"type": "string"}, {"type": "object", "properties": {"number": {"type": "integer"}}, "required": ["number"]}]},
          "volume_index": {"type": "integer", "minimum": 0}, "allow_nonuniform": {"type": "boolean"},
          "orthanc": {"type": "object", "properties": {"url": {"type": "string"}, "series": {"type": "string"}}},
          "dicomweb": {"type": "object", "properties": {"url": {"type": "string"}, "study": {"type": "string"}, "series": {"type": "string"}}}}}}}},
        "responses": {"200": {"description": "ready", "content": {"application/json": {"schema": {"$ref": "#/components/schemas/VolumeSummary"}}}},
                      "202": {"description": "loading", "content": {"application/json": {"schema": {"$ref": "#/components/schemas/VolumeSummary"}}}},
                      "400": {"$ref": "#/components/responses/Refused"}, "403": {"$ref": "#/components/responses/Refused"},
                      "404": {"$ref": "#/components/responses/Refused"}, "415": {"$ref": "#/components/responses/Refused"},
                      "503": {"$ref": "#/components/responses/Refused"}}}},
    "/v1/volumes/{id}": {"get": {"summary": "a volume: geometry, histogram, series UID, monochrome1 once ready",
      "parameters": [{"name": "id", "in": "path", "required": true, "schema": {"type": "string", "pattern": "[A-Za-z0-9_.\\-]+"}}],
      "responses": {"200": {"$ref": "#/components/responses/Json"}, "404": {"$ref": "#/components/responses/Refused"},
                    "410": {"$ref": "#/components/responses/Refused"}, "503": {"$ref": "#/components/responses/Refused"}}}},
    "/v1/volumes/{id}/value": {"get": {"summary": "the sample nearest an LPS point (the viewer's value probe)",
      "parameters": [{"name": "id", "in": "path", "required": true, "schema": {"type": "string", "pattern": "[A-Za-z0-9_.\\-]+"}},
                     {"name": "x", "in": "query", "required": true, "schema": {"type": "number"}},
                     {"name": "y", "in": "query", "required": true, "schema": {"type": "number"}},
                     {"name": "z", "in": "query", "required": true, "schema": {"type": "number"}}],
      "responses": {"200": {"$ref": "#/components/responses/Json"}, "400": {"$ref": "#/components/responses/Refused"},
                    "404": {"$ref": "#/components/responses/Refused"}, "409": {"$ref": "#/components/responses/Refused"}}}},
    "/v1/renders": {"post": {"summary": "render a scene (deferred pipeline); the frame by Accept",
      "requestBody": {"required": true, "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Scene"}}}},
      "responses": {"200": {"$ref": "#/components/responses/Frame"}, "204": {"description": "superseded"},
                    "400": {"$ref": "#/components/responses/Refused"}, "404": {"$ref": "#/components/responses/Refused"},
                    "406": {"$ref": "#/components/responses/Refused"}, "409": {"$ref": "#/components/responses/Refused"},
                    "410": {"$ref": "#/components/responses/Refused"}, "503": {"$ref": "#/components/responses/Refused"}}}},
    "/v1/renders/{id}": {"get": {"summary": "a stored render's metadata", "parameters": [{"$ref": "#/components/parameters/render"}],
      "responses": {"200": {"$ref": "#/components/responses/Json"}, "404": {"$ref": "#/components/responses/Refused"}, "410": {"$ref": "#/components/responses/Refused"}}}},
    "/v1/renders/{id}/image.png": {"get": {"summary": "the stored PNG, immutable", "parameters": [{"$ref": "#/components/parameters/render"}],
      "responses": {"200": {"description": "PNG", "content": {"image/png": {"schema": {"type": "string", "format": "binary"}}}}, "304": {"description": "not modified"}, "404": {"$ref": "#/components/responses/Refused"}}}},
    "/v1/renders/{id}/image.jpg": {"get": {"summary": "the stored JPEG, immutable", "parameters": [{"$ref": "#/components/parameters/render"}],
      "responses": {"200": {"description": "JPEG", "content": {"image/jpeg": {"schema": {"type": "string", "format": "binary"}}}}, "304": {"description": "not modified"}, "404": {"$ref": "#/components/responses/Refused"}}}},
    "/v1/renders/{id}/depth.exr": {"get": {"summary": "nearest kept crossing per pixel, float32 EXR channel Z",
      "parameters": [{"$ref": "#/components/parameters/render"}, {"name": "tissue", "in": "query", "schema": {"type": "integer"}}],
      "responses": {"200": {"description": "EXR", "content": {"image/x-exr": {"schema": {"type": "string", "format": "binary"}}}}, "400": {"$ref": "#/components/responses/Refused"}, "404": {"$ref": "#/components/responses/Refused"}}}},
    "/v1/renders/{id}/depth": {"get": {"summary": "depth and world point under a pixel",
      "parameters": [{"$ref": "#/components/parameters/render"}, {"name": "x", "in": "query", "required": true, "schema": {"type": "integer"}},
                     {"name": "y", "in": "query", "required": true, "schema": {"type": "integer"}}, {"name": "tissue", "in": "query", "schema": {"type": "integer"}}],
      "responses": {"200": {"$ref": "#/components/responses/Json"}, "400": {"$ref": "#/components/responses/Refused"}, "404": {"$ref": "#/components/responses/Refused"}}}},
    "/v1/renders/{id}/composite": {"post": {"summary": "re-composite a stored render with changes (colour, opacity, light, cut planes)",
      "parameters": [{"$ref": "#/components/parameters/render"}],
      "requestBody": {"required": true, "content": {"application/json": {"schema": {"type": "object", "properties": {
        "quality": {"type": "string", "enum": ["interactive", "still"]}, "tissues": {"type": "array"}, "cut_planes": {"type": "array"}, "light": {"type": "object"}}}}}},
      "responses": {"200": {"$ref": "#/components/responses/Frame"}, "400": {"$ref": "#/components/responses/Refused"},
                    "404": {"$ref": "#/components/responses/Refused"}, "406": {"$ref": "#/components/responses/Refused"}, "503": {"$ref": "#/components/responses/Refused"}}}},
    "/v1/shells": {"post": {"summary": "build or reuse a binary shell, its statistics",
      "requestBody": {"required": true, "content": {"application/json": {"schema": {"type": "object", "required": ["volume", "iso"], "properties": {
        "volume": {"type": "string"}, "iso": {"type": "number"}, "iso_high": {"type": "number"}, "filter": {"type": "object"}}}}}},
      "responses": {"200": {"$ref": "#/components/responses/Json"}, "400": {"$ref": "#/components/responses/Refused"}, "409": {"$ref": "#/components/responses/Refused"}}}},
    "/v1/projections": {"post": {"summary": "MPR, MIP, MinIP or CVP as a grey PNG",
      "requestBody": {"required": true, "content": {"application/json": {"schema": {"type": "object", "required": ["volume"], "properties": {
        "volume": {"type": "string"}, "quality": {"type": "string", "enum": ["interactive", "still"]},
        "mode": {"type": "string", "enum": ["mpr", "mip", "minip", "cvp"]}, "width": {"type": "integer"}, "height": {"type": "integer"},
        "filter": {"type": "object"}, "window": {"type": "object"}, "plane": {"type": "object"}, "camera": {"type": "object"},
        "slab": {"type": "object"}, "threshold": {"type": "number"}, "exact": {"type": "boolean"}, "skip": {"type": "boolean"}}}}}},
      "responses": {"200": {"description": "PNG", "content": {"image/png": {"schema": {"type": "string", "format": "binary"}}}}, "400": {"$ref": "#/components/responses/Refused"}, "409": {"$ref": "#/components/responses/Refused"}}}}
  }
})json";
  return doc;
}

}  // namespace isocast::server
