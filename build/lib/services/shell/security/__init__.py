"""The secured profile: TLS links, authenticated identities and a default-deny ACL.

``acl`` declares who may do what on the bus; ``certs`` makes the project CA, the
certificates, keys and passwords (``qddhand certs init``); ``profile`` turns a service's
options into the Zenoh TLS, authentication and access-control configuration.
"""
