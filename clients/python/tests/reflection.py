"""gRPC server reflection (v1alpha, what grpcio-reflection's stock client speaks) on a live
advisor: it lists the advisor's service, and a descriptor pool fed by it resolves
selftransfer.v1.AdvisorService, its methods and their messages.

    python reflection.py ADDR
"""
import sys

import grpc
from google.protobuf.descriptor_pool import DescriptorPool
from grpc_reflection.v1alpha.proto_reflection_descriptor_database import (
    ProtoReflectionDescriptorDatabase)

from checks import report

with grpc.insecure_channel(sys.argv[1]) as channel:
    db = ProtoReflectionDescriptorDatabase(channel)
    services = sorted(db.get_services())
    pool = DescriptorPool(db)
    service = pool.FindServiceByName("selftransfer.v1.AdvisorService")
    methods = {m.name: [m.input_type.full_name, m.output_type.full_name,
                        m.client_streaming, m.server_streaming] for m in service.methods}
    fields = [f.name for f in pool.FindMessageTypeByName("selftransfer.v1.IntersectRequest").fields]
    report({"services": services, "methods": methods, "intersect_request_fields": fields,
            "file": service.file.name})
